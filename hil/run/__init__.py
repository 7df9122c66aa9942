"""Runs: `hil sim` (`sim`), three node processes on one bus (`processes`, watched by
`supervise`, recorded by `recorder` through `logfile`), one node in this process (`node_main`),
the keys of a run (`keys`) and the verdicts of its log (`verdicts`), the CAN-free closed loop
(`closedloop`) and open loop (`openloop`), the live bus tools (`monitor`) and a progress line
(`progress`).

``hil.run.simulate``, ``hil.run.run_processes`` and the other names of the module ``hil.run``
before 0.2.0 are forwarded to their new modules for one release, with a DeprecationWarning."""

from hil.legacy import forwarder

_MOVED = {
    "simulate": "hil.run.sim",
    "RunResult": "hil.run.result",
    "ROLES_START_ORDER": "hil.run.result",
    "new_run_dir": "hil.runfolder.layout",
    "write_scenario": "hil.runfolder.layout",
    "RunError": "hil.run.supervise",
}

__getattr__ = forwarder(__name__, "hil.run.processes", _MOVED)
