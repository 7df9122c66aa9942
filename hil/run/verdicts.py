"""The authenticity verdicts of a run's log (``bus.auth``): the recorder holds every key and
judges each frame of the log in its order after the run, streamed from the file
(`hil.analysis.auth_verdicts`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can

from hil.analysis.auth_verdicts import write_verdicts
from hil.protocol import Protocol
from hil.run.keys import RunAuth

__all__ = ["judging", "write_run_verdicts"]


def judging(
    record: Callable[[can.Message], None], protocol: Protocol, auth: RunAuth, memo: dict | None
) -> tuple[Callable[[can.Message], None], Callable[[Path], None] | None]:
    """`hil sim`'s recorder: `record` as it is, and a function that, after the run, judges the
    frames of the folder's bus.log in log order, streamed from the file (as `hil run`'s recorder
    does: the verdicts are the log's, not the loop's; no frame is kept, a verdict is a byte;
    `hil.analysis.auth_verdicts`) and writes ``bus.auth`` (None without authentication). The
    verify reuses the senders' MACs through the nodes' `memo`. Not in the loop: the loop's real-
    time factor is the rig's stepping, not the log's audit."""
    config = auth.config(None, protocol, memo)
    if config is None:
        return record, None

    def write(run_dir: Path) -> None:
        write_verdicts(run_dir, protocol, config)

    return record, write


def write_run_verdicts(run_dir: Path, protocol: Protocol, auth: RunAuth) -> None:
    """``bus.auth`` of a `hil run`: its parent, the recorder, holds every key and judges each
    frame of the log after the run (`hil.analysis.auth_verdicts`)."""
    config = auth.config(None, protocol)
    if config is not None and (run_dir / "bus.log").exists():
        write_verdicts(run_dir, protocol, config)
