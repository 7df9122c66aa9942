"""Runs: `hil sim` (`sim`), three node processes on one bus (`processes`, watched by
`supervise`, recorded by `recorder` through `logfile`), one node in this process (`node_main`),
the keys of a run (`keys`) and the verdicts of its log (`verdicts`), the CAN-free closed loop
(`closedloop`) and open loop (`openloop`), the live bus tools (`monitor`) and a progress line
(`progress`).

``hil.run.simulate``, ``hil.run.run_processes`` and the other names of the module ``hil.run``
before 0.2.0 are forwarded to their new modules for one release, with a DeprecationWarning."""

from __future__ import annotations

import importlib
import warnings
from typing import Any

_MOVED = {
    "simulate": "hil.run.sim",
    "RunResult": "hil.run.result",
    "ROLES_START_ORDER": "hil.run.result",
    "new_run_dir": "hil.runfolder.layout",
    "write_scenario": "hil.runfolder.layout",
    "RunError": "hil.run.supervise",
}


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    where = _MOVED.get(name, "hil.run.processes")
    try:
        value = getattr(importlib.import_module(where), name)
    except AttributeError:
        raise AttributeError(f"module 'hil.run' has no attribute {name!r}") from None
    warnings.warn(
        f"hil.run.{name} moved to {where}.{name} in clutch-hil 0.2.0; the old name goes in the "
        "next release",
        DeprecationWarning,
        stacklevel=2,
    )
    return value
