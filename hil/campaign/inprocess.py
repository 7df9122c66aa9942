"""A `hil sim` cell in the process of a long-lived Dask worker: the imports and the DBC
(`hil.protocol.Protocol.shared`) are done once per worker, not once per cell. The run is made
with the calls that ``hil sim`` makes with the cell's command line (the campaign is below the
command line: it does not call it).

Each cell stays as isolated as a process of its own would keep it: its own folder, its own
stdout and stderr (``stdout.txt``, ``stderr.txt`` of the folder, as a subprocess's), its own bus
(`hil.run.sim`'s private in-process channel), its own seeded state (every random source of a
run is built from its seed; no module keeps a run's state), warnings shown again for each cell.

The wall-time limit: a timer thread that, at the limit, writes the cell's outcome (timed out)
and kills this process (SIGKILL). The worker's nanny starts a fresh worker in its place and
Dask runs the killed worker's task again, which finds the outcome written
(`hil.campaign.execute.run_cell`); the worker runs one cell at a time, so no other cell is
lost with it. A cell that holds the interpreter lock past its limit is ended by
faulthandler's watchdog (a C thread) `INTERRUPT_GRACE_S` later, without an outcome (Dask then
runs the cell again, up to its limit of worker deaths per task). Only in a worker with a
nanny (`in_nanny_worker`): elsewhere (no process to spare) a cell runs as a subprocess.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import sys
import threading
import traceback
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from hil.campaign.cells import Cell, toml_value
from hil.errors import HilError

INTERRUPT_GRACE_S = 15.0
"""After the limit, before a process that does not end (subprocess, interpreter lock) is killed."""


def in_nanny_worker() -> bool:
    """True in a Dask worker process that a nanny starts again when it dies (the workers of a
    `LocalCluster` of processes, `dask worker` with its default nanny)."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):  # not in a worker's task
        return False
    return getattr(worker, "nanny", None) is not None


def run_in_process(
    cell: Cell, folder: Path, *, figures: bool, on_timeout: Callable[[], None]
) -> int:
    """The cell's `hil sim` run in this thread, its stdout and stderr in the files of `folder`;
    its exit status. At the cell's limit: `on_timeout()`, then this process is killed."""
    with (
        open(folder / "stdout.txt", "w", encoding="utf-8", buffering=1) as stdout,
        open(folder / "stderr.txt", "w", encoding="utf-8", buffering=1) as stderr,
        warnings.catch_warnings(),  # the filters as they were, each warning once per cell again
        contextlib.redirect_stdout(stdout),
        contextlib.redirect_stderr(stderr),
    ):
        watchdog = _Watchdog(cell.timeout_s, stderr, on_timeout)
        try:
            return _ending_as_hil_sim(cell, folder, figures)
        finally:
            watchdog.stop()


def _ending_as_hil_sim(cell: Cell, folder: Path, figures: bool) -> int:
    """`_sim`, ending as ``python -m hil sim`` ends (`hil.cli`): an error of the rig's is its
    one line and its exit status, any other exception its traceback and 1."""
    try:
        return _sim(cell, folder, figures)
    except HilError as exc:
        print(f"hil sim: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except Exception:  # noqa: BLE001  (what the interpreter prints for an uncaught one)
        traceback.print_exc()
        return 1


def _sim(cell: Cell, folder: Path, figures: bool) -> int:
    """What ``hil sim`` does with the cell's command line (`Cell.argv`; `hil.cli.sim`): the
    scenario with the cell's overrides, its faults, a fresh key, then the same run and lines
    (`hil.run.console.sim_and_report`)."""
    from hil.faults import parse_fault
    from hil.run.console import sim_and_report
    from hil.run.keys import run_auth
    from hil.scenario.load import load_scenario

    sets = [f"{k}={toml_value(v)}" for k, v in sorted(cell.overrides.items())]
    scenario = load_scenario(cell.scenario, sets)
    faults = [parse_fault(text) for text in cell.faults]
    sim_and_report(
        scenario, folder, seed=cell.seed, auth=run_auth(), faults=faults, figures=figures
    )
    return 0


class _Watchdog:
    """The cell's wall-time limit: at `limit_s`, a note on the cell's stderr, `on_timeout()`,
    and SIGKILL to this process; unless `stop` came first."""

    def __init__(self, limit_s: float, stderr: TextIO, on_timeout: Callable[[], None]) -> None:
        self.limit_s, self.stderr, self.on_timeout = limit_s, stderr, on_timeout
        self._lock = threading.Lock()
        self._ended = False
        faulthandler.dump_traceback_later(limit_s + INTERRUPT_GRACE_S, exit=True, file=stderr)
        self._timer = threading.Timer(limit_s, self._expire)
        self._timer.daemon = True
        self._timer.start()

    def _expire(self) -> None:
        with self._lock:  # held to the end: the cell cannot write its own outcome any more
            if self._ended:
                return
            self._ended = True
            try:
                print(
                    f"hil campaign: the cell is over its wall-time limit of {self.limit_s:g} s: "
                    "its worker process is killed (a fresh one takes its place)",
                    file=self.stderr,
                    flush=True,
                )
                self.on_timeout()
            finally:
                os.kill(os.getpid(), signal.SIGKILL)

    def stop(self) -> None:
        """The cell ended: no limit any more (waits for the kill if the limit came first)."""
        self._timer.cancel()
        with self._lock:
            self._ended = True
        faulthandler.cancel_dump_traceback_later()
