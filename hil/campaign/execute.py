"""One cell: its run in a folder of its own, with a wall-time limit, in a Dask worker's process
or as a subprocess of the installed CLI.

`run_cell` runs a `hil sim` cell on a Dask worker with a nanny in the worker's own process
(`hil.campaign.inprocess`: at the limit its outcome is written and the worker killed, the
nanny starts a fresh one); any other cell (lockstep, realtime, or not in such a worker)
starts ``python -m hil sim|run ... --out DIR``, waits at most the cell's wall-time limit (then
SIGTERM, `hil`'s Ctrl-C, to the run's pid, which stops its nodes, and SIGKILL if it does not
end). Either way the outcome: exit status, stderr's tail, the first exception found on stderr
or a node's console, metrics.json, the faults.jsonl event count. The outcome is written last,
as ``cell.json``: a folder that holds it is a finished cell (`finished_outcome`), which a
resumed campaign does not run again.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hil.campaign.cells import Cell
from hil.campaign.inprocess import INTERRUPT_GRACE_S, in_nanny_worker, run_in_process

CELL_FILE = "cell.json"
STDERR_TAIL_LINES = 15


def cell_dir(out: Path, cell: Cell) -> Path:
    return out / "cells" / cell.id


def finished_outcome(out: Path, cell: Cell) -> dict[str, Any] | None:
    """The stored outcome of `cell` under `out`, if its run finished (same spec), else None."""
    path = cell_dir(out, cell) / CELL_FILE
    try:
        outcome = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(outcome, dict) or outcome.get("spec") != cell.spec():
        return None
    return outcome if outcome.get("finished") is True else None


def run_cell(cell: Cell, out: str, *, figures: bool) -> dict[str, Any]:
    """Run the cell into ``out/cells/<id>`` (a folder left by an unfinished attempt is cleared;
    a finished one's outcome is returned as it is: Dask runs the task of a worker that a cell
    over its limit killed again). `figures`: the run's figures (PNG) too."""
    done = finished_outcome(Path(out), cell)
    if done is not None:
        return done
    folder = cell_dir(Path(out), cell)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    argv = cell.argv(str(folder), figures=figures)
    start = time.monotonic()
    if cell.clock == "sim" and in_nanny_worker():

        def timed_out() -> None:
            _finish(cell, folder, argv, (None, True, os.getpid()), time.monotonic() - start)

        code = run_in_process(cell, folder, figures=figures, on_timeout=timed_out)
        run: tuple[int | None, bool, int] = (code, False, os.getpid())
    else:
        with _bus_held(cell):
            run = _subprocess(argv, folder, cell.timeout_s)
    return _finish(cell, folder, argv, run, time.monotonic() - start)


@contextmanager
def _bus_held(cell: Cell) -> Iterator[None]:
    """The cells given one bus (`Cell.bus`) run on it one at a time (a run refuses a bus that
    another run's traffic is on): a Dask lock named by the bus, held for the run."""
    if not cell.bus:
        yield
        return
    try:
        from distributed import Lock, get_worker

        get_worker()
    except (ImportError, ValueError):  # not in a Dask worker: one cell at a time anyway
        yield
        return
    with Lock("hil-bus " + " ".join(cell.bus)):
        yield


def _subprocess(argv: list[str], folder: Path, timeout_s: float) -> tuple[int | None, bool, int]:
    """``argv`` as a subprocess, its output in the folder's files: (exit status, timed out, pid)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with (
        open(folder / "stdout.txt", "wb") as stdout,
        open(folder / "stderr.txt", "wb") as stderr,
    ):
        child = subprocess.Popen(
            argv, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL, env=env
        )
        try:
            code, timed_out = _wait(child, timeout_s)
        finally:
            if child.poll() is None:  # the worker itself was interrupted
                child.kill()
                child.wait(5.0)
    return code, timed_out, child.pid


def _finish(
    cell: Cell,
    folder: Path,
    argv: list[str],
    run: tuple[int | None, bool, int],
    wall_s: float,
) -> dict[str, Any]:
    """The cell's outcome from its run (exit status, timed out, pid) and folder, written as
    ``cell.json`` (atomically: a folder with it is a finished cell)."""
    code, timed_out, pid = run
    outcome = {
        "id": cell.id,
        "spec": cell.spec(),
        "argv": argv[1:],
        "exit_status": code,
        "timed_out": timed_out,
        "timeout_s": cell.timeout_s,
        "wall_s": round(wall_s, 3),
        "host": socket.gethostname(),
        "pid": pid,  # of the run's process: the worker's own for a cell run in the worker
        "in_worker": pid == os.getpid(),
        "stderr_tail": _tail(folder / "stderr.txt"),
        "exception": _exception(folder),
        "intrusion": _intrusion(folder),
        "metrics": _json(folder / "metrics.json"),
        "fault_events": _count_lines(folder / "faults.jsonl"),
        "run_dir": str(folder),
        "finished": True,
    }
    tmp = folder / (CELL_FILE + ".tmp")
    tmp.write_text(json.dumps(outcome, indent=1) + "\n", encoding="utf-8")
    tmp.replace(folder / CELL_FILE)
    return outcome


def _wait(child: subprocess.Popen[bytes], timeout_s: float) -> tuple[int | None, bool]:
    try:
        return child.wait(timeout_s), False
    except subprocess.TimeoutExpired:
        pass
    # as Ctrl-C (`hil` takes SIGTERM as Ctrl-C: `hil run` stops every node it started); not
    # SIGINT, which a worker started from a non-interactive shell's `&` job passes on ignored
    child.send_signal(signal.SIGTERM)
    try:
        return child.wait(INTERRUPT_GRACE_S), True
    except subprocess.TimeoutExpired:
        child.kill()
        return child.wait(5.0), True


def _tail(path: Path) -> list[str]:
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return []
    # a progress line rewritten with \r: keep its last state
    return [line.rsplit("\r", 1)[-1] for line in lines if line.strip()][-STDERR_TAIL_LINES:]


def _exception(folder: Path) -> str | None:
    """The last line of the first traceback on the run's stderr or a node's console."""
    for path in [folder / "stderr.txt", *sorted((folder / "nodes").glob("*.txt"))]:
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
        at = text.find("Traceback (most recent call last)")
        if at < 0:
            continue
        lines = text[at:].splitlines()
        end = next(
            (line for line in lines[1:] if line and not line.startswith((" ", "\t"))), lines[-1]
        )
        where = "" if path.name == "stderr.txt" else f"{path.stem}: "
        return where + end.strip()
    return None


def _intrusion(folder: Path) -> str | None:
    """The first line naming an intruder that stopped the run (`hil.node.foreign.IntrusionError`, "a
    ... this node did not send") on the run's stderr or a node's console: the rig's defence
    against frames of a node's own id that it did not send."""
    for path in [folder / "stderr.txt", *sorted((folder / "nodes").glob("*.txt"))]:
        try:
            lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            continue
        for line in lines:
            if "IntrusionError" in line or "this node did not send" in line:
                return line.strip()[:300]
    return None


def _json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _count_lines(path: Path) -> int | None:
    try:
        with open(path, "rb") as f:
            return sum(1 for line in f if line.strip())
    except OSError:
        return None
