"""The authenticity verdicts of a run's log (``bus.auth``): the recorder holds every key and
judges each frame in log order (`hil.analysis.auth_verdicts`): `hil sim`'s as it records it,
`hil run`'s from the log after the run."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can

from hil.analysis.auth_verdicts import LogVerifier, write_verdicts
from hil.protocol import Protocol
from hil.run.keys import RunAuth

__all__ = ["judging", "write_run_verdicts"]


def judging(
    record: Callable[[can.Message], None], protocol: Protocol, auth: RunAuth, memo: dict | None
) -> tuple[Callable[[can.Message], None], Callable[[Path], None] | None]:
    """`hil sim`'s recorder: records each frame (`record`) and judges it at once, in log order,
    holding every key (`hil.analysis.auth_verdicts`, as `hil run`'s recorder judges its log after
    the run: the verdicts are the log's, not the loop's; no frame is kept, a verdict is a byte);
    the second function writes ``bus.auth`` into the folder given (None without
    authentication). The verify reuses the senders' MACs through the nodes' `memo`."""
    config = auth.config(None, protocol, memo)
    if config is None:
        return record, None
    verifier = LogVerifier(protocol, config)
    judge = verifier.judge

    def both(msg: can.Message) -> None:
        record(msg)
        judge(msg)

    def write(run_dir: Path) -> None:
        verifier.write(run_dir)

    return both, write


def write_run_verdicts(run_dir: Path, protocol: Protocol, auth: RunAuth) -> None:
    """``bus.auth`` of a `hil run`: its parent, the recorder, holds every key and judges each
    frame of the log after the run (`hil.analysis.auth_verdicts`)."""
    config = auth.config(None, protocol)
    if config is not None and (run_dir / "bus.log").exists():
        write_verdicts(run_dir, protocol, config)
