"""One cell: its run as a subprocess of the installed CLI, in a folder of its own, with a limit.

Runs on a Dask worker (or anywhere): `run_cell` starts ``python -m hil sim|run ... --out DIR``,
waits at most the cell's wall-time limit (then SIGTERM, `hil`'s Ctrl-C, to the run's pid,
which stops its nodes, and SIGKILL if it does not end), and returns the outcome: exit status,
stderr's tail, the first exception found on stderr or a node's console, metrics.json, the
faults.jsonl event count. The outcome is written last, as ``cell.json``: a folder that holds
it is a finished cell (`finished_outcome`), which a resumed campaign does not run again.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

from hil.campaign.cells import Cell

CELL_FILE = "cell.json"
STDERR_TAIL_LINES = 15
INTERRUPT_GRACE_S = 15.0  # after SIGTERM to a run that went over its limit, before SIGKILL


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


def run_cell(cell: Cell, out: str) -> dict[str, Any]:
    """Run the cell into ``out/cells/<id>`` (a folder left by an unfinished attempt is cleared)."""
    folder = cell_dir(Path(out), cell)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    argv = cell.argv(str(folder))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    start = time.monotonic()
    with (
        open(folder / "stdout.txt", "wb") as stdout,
        open(folder / "stderr.txt", "wb") as stderr,
    ):
        child = subprocess.Popen(
            argv, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL, env=env
        )
        try:
            code, timed_out = _wait(child, cell.timeout_s)
        finally:
            if child.poll() is None:  # the worker itself was interrupted
                child.kill()
                child.wait(5.0)
    wall_s = time.monotonic() - start
    outcome = {
        "id": cell.id,
        "spec": cell.spec(),
        "argv": argv[1:],
        "exit_status": code,
        "timed_out": timed_out,
        "timeout_s": cell.timeout_s,
        "wall_s": round(wall_s, 3),
        "host": socket.gethostname(),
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
