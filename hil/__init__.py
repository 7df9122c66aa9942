"""clutch-hil: the rig around the firmware (protocol, buses, nodes, plant, runs, reports)."""

from __future__ import annotations

from hil import legacy as _legacy

_legacy.install()  # the module paths before 0.2.0, for one release (hil.legacy)


def __getattr__(name: str) -> str:
    """``hil.__version__``, read from the installed metadata when first asked for (importing
    `importlib.metadata` costs every command a few tens of milliseconds)."""
    if name != "__version__":
        raise AttributeError(f"module 'hil' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        found = version("clutch-hil")
    except PackageNotFoundError:  # running from a source tree without installation
        found = "0+unknown"
    globals()["__version__"] = found
    return found
