"""clutch-hil: the rig around the firmware (protocol, buses, nodes, plant, runs, reports)."""

from __future__ import annotations

import importlib
import sys
from typing import Any

from hil import legacy as _legacy

_legacy.install()  # the module paths before 0.2.0, for one release (hil.legacy)


class _DeferredAsammdf:
    """python-can imports asammdf (with numpy and pandas) when ``can`` itself is imported, if
    it is installed (the ``mf4`` extra): 0.35 s more at every start of every process of the rig
    (measured: ``import can`` 0.10 s without it, 0.45 s with it). So python-can's own import
    of it fails until an MF4 log is read or written (`enable_mf4`); the rig's MF4 export
    (`hil.analysis.mf4`) imports asammdf itself, when it runs."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> None:
        if name == "asammdf" and _importer() == "can.io.mf4":
            raise ImportError("asammdf: deferred until an MF4 log is used (hil.enable_mf4)")


def _importer() -> str | None:
    """The module that runs an ``import`` now (the first frame outside the import system)."""
    frame = sys._getframe(2)
    while frame is not None and frame.f_globals.get("__name__", "").startswith("importlib"):
        frame = frame.f_back  # type: ignore[assignment]
    return frame.f_globals.get("__name__") if frame is not None else None


_DEFERRED = _DeferredAsammdf()
if "can" not in sys.modules:  # (a tool that imported python-can first keeps its MF4 as it is)
    sys.meta_path.insert(0, _DEFERRED)


def enable_mf4() -> None:
    """python-can's MF4 reader and writer as installed: asammdf no longer deferred, and
    python-can's MF4 module loaded again if it was loaded without it."""
    if _DEFERRED in sys.meta_path:
        sys.meta_path.remove(_DEFERRED)
    module = sys.modules.get("can.io.mf4")
    if module is not None and getattr(module, "asammdf", None) is None:
        importlib.reload(module)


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
