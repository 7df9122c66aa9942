"""clutch-hil: the rig around the firmware (protocol, buses, nodes, plant, runs, reports)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("clutch-hil")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"

from hil import legacy as _legacy

_legacy.install()  # the module paths before 0.2.0, for one release (hil.legacy)
