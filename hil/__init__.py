"""clutch-hil: the rig around the firmware (protocol, buses, nodes, plant, runs, reports)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("clutch-hil")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"
