"""Watching the node processes of a run (`hil.run.processes.run_processes`): their start (`wait_ready`),
the run until its end or the first failure (`supervise`), the failure's partial report
(`report_failure`) and the stop of every child, by pid (`stop_all`)."""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from firmware_sim.timebase import STEP_S
from hil.errors import RunFailure
from hil.run.progress import ProgressLine
from hil.run.recorder import RunRecorder

POLL_S = 0.005
"""How often the parent looks at the children: the start and the end of a run are seen within it."""
FOLLOWER_GRACE_S = 5.0
"""How long the plant may take to exit after a follower has: longer, the follower ended first."""


class RunError(RunFailure, RuntimeError):
    """A run that failed: a node died, did not start, or the run was interrupted.

    `failed_node`: the role of the node that failed (None when no node is to blame)."""

    def __init__(self, message: str, failed_node: str | None = None) -> None:
        super().__init__(message)
        self.failed_node = failed_node


class RunInterrupted(RunError):
    """Ctrl-C or SIGTERM during a run: every node stopped; exit 130, as any interrupted command."""

    exit_code = 130


def tail(path: Path, n: int = 5) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in lines[-n:])


def wait_ready(
    role: str, child: subprocess.Popen[bytes], ready: Path, timeout_s: float, nodes_dir: Path
) -> None:
    deadline = time.monotonic() + timeout_s
    while not ready.exists():
        code = child.poll()
        if code is not None:
            raise RunError(
                f"node {role.upper()} exited with code {code} while starting "
                f"(see {nodes_dir / (role + '.txt')}):\n{tail(nodes_dir / (role + '.txt'))}"
            )
        if time.monotonic() > deadline:
            raise RunError(f"node {role.upper()} did not open its bus within {timeout_s:.0f} s")
        time.sleep(POLL_S)


#: After a follower (ECU, TCU) fails, the run goes on this long (wall time, or until the plant
#: ends) so that the log shows how the others react; then every node is stopped.
FOLLOWER_FAILURE_GRACE_S = 3.0


@dataclass(frozen=True)
class Failure:
    """A node that exited with an error: its role, exit code and the step the run had reached."""

    role: str
    code: int
    step: int
    nodes_dir: Path

    def message(self) -> str:
        console = self.nodes_dir / f"{self.role}.txt"
        return (
            f"node {self.role.upper()} exited with code {self.code} at step {self.step} "
            f"(see {console}):\n{tail(console)}"
        )


def supervise(
    children: dict[str, subprocess.Popen[bytes]],
    progress: RunRecorder,
    total_steps: int,
    out: TextIO | None,
    nodes_dir: Path,
    may_end: AbstractSet[str] = frozenset(),
) -> Failure | None:
    """Wait for the end of the run; return the first node that failed (None: every node
    ended well). A failed plant ends the run at once; after a failed follower the run goes on
    for `FOLLOWER_FAILURE_GRACE_S` or until the plant has ended."""
    line = ProgressLine(out)
    plant_done_at: float | None = None
    early_at: float | None = None
    failure: Failure | None = None
    failed_at = 0.0
    while True:
        if progress.broken is not None:  # the recorder's bus broke for good
            raise RunError(f"the recorder stopped: {progress.broken}")
        for role, child in children.items():
            code = child.poll()
            if code not in (None, 0) and failure is None:
                failure = Failure(role, code, max(progress.step, 0), nodes_dir)
                failed_at = time.monotonic()
        if failure is not None and (
            failure.role == "plant"
            or children["plant"].poll() is not None
            or time.monotonic() - failed_at > FOLLOWER_FAILURE_GRACE_S
        ):
            line.done(
                f"  t = {max(progress.step, 0) * STEP_S:6.2f} s: {failure.role.upper()} failed"
            )
            return failure
        if all(c.poll() == 0 for r, c in children.items() if r not in may_end):
            break
        early = [r for r, c in children.items() if r not in ("plant", *may_end) and c.poll() == 0]
        if early and children["plant"].poll() is None:  # only the plant ends a run
            early_at = early_at or time.monotonic()
            if time.monotonic() - early_at > FOLLOWER_GRACE_S:
                raise RunError(
                    f"node {early[0].upper()} ended before the plant ended the run "
                    f"(see {nodes_dir / (early[0] + '.txt')}):\n"
                    f"{tail(nodes_dir / (early[0] + '.txt'))}"
                )
        if children["plant"].poll() == 0:
            plant_done_at = plant_done_at or time.monotonic()
            if time.monotonic() - plant_done_at > 10.0:
                late = [r.upper() for r, c in children.items() if c.poll() is None]
                raise RunError(
                    f"node(s) {', '.join(late)} did not stop after the end of the scenario"
                )
        step = max(progress.step, 0)
        line.update(f"  t = {step * STEP_S:6.2f} / {total_steps * STEP_S:.2f} s")
        time.sleep(POLL_S)
    line.done(f"  t = {total_steps * STEP_S:6.2f} / {total_steps * STEP_S:.2f} s: done")
    return None


def report_failure(run_dir: Path, failure: Failure) -> RunError:
    """metrics.json for the partial log, marked incomplete and naming the failed node; the
    error that ends the run."""
    from hil.analysis.report import write_report  # noqa: PLC0415  (the report stack: only on failure)

    message = failure.message()
    status = {"run_complete": False, "failed_node": failure.role.upper(), "failure": message}
    (run_dir / "run_status.json").write_text(json.dumps(status, indent=2) + "\n")
    try:
        write_report(run_dir)
    except Exception as exc:  # noqa: BLE001  (the run failed already: say why, keep the cause)
        message += f"\n(no metrics.json for the partial log: {type(exc).__name__}: {exc})"
    return RunError(message, failed_node=failure.role.upper())


def stop_all(children: dict[str, subprocess.Popen[bytes]], grace_s: float = 5.0) -> None:
    """SIGTERM every live child, wait, then SIGKILL what is left; only our own children, by pid."""
    live = [c for c in children.values() if c.poll() is None]
    for child in live:
        child.terminate()
    deadline = time.monotonic() + grace_s
    for child in live:
        try:
            child.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait(5.0)
