"""Authenticity of a recorded log: the verdict of every frame, beside ``bus.log``.

The recorder of `hil run` and `hil sim` holds every sender's key; at the end of the run it
verifies the log as a receiver would (`verify_log`: MAC and freshness of each authenticated
frame, a secured I-PDU collection's authentic frame with its crypto PDU, the epoch from the
first authentic tick) and writes ``bus.auth``: one line per frame of ``bus.log``, in its
order, with one of the `VERDICTS`. `hil report` computes its figures from the frames that are
not forged or replayed (`hil.decode.decode_log` with `verdicts`); `hil decode --key-file`
verifies a log by itself.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

from hil.decode import FORGED, LogProblem, iter_frames
from hil.messages import HilTick
from hil.protocol import Protocol, Receiver, RejectReason
from hil.protocol.secoc import AuthConfig

VERDICTS_FILE = "bus.auth"
AUTHENTIC = "authentic"
FAILED_MAC = "failed MAC"
STALE = "stale"
UNAUTHENTICATED = "not authenticated"
REJECTED = "rejected"
"""Not judged by its MAC: bad length, CRC, range or alive counter (the E2E checks)."""
VERDICTS = (AUTHENTIC, FAILED_MAC, STALE, UNAUTHENTICATED, REJECTED)
assert frozenset({FAILED_MAC, STALE}) == FORGED  # the frames that never enter a figure


def verify_log(path: str | os.PathLike[str], protocol: Protocol, auth: AuthConfig) -> list[str]:
    """The verdict of every frame of the log at `path`, in log order."""
    session = auth.session()
    receiver = Receiver(protocol, protocol.specs, resync_frames=2, session=session)
    verdicts: list[str] = []
    held: dict[int, int] = {}  # id(Pending) -> index of its frame
    tick = HilTick.NAME
    for _where, item in iter_frames(path):
        if isinstance(item, LogProblem):
            continue
        index = len(verdicts)
        verdicts.append(REJECTED)
        decoded = receiver.accept(item)
        for p in receiver.dropped:  # waited for a crypto PDU that never verified
            verdicts[held.pop(id(p))] = FAILED_MAC
        if receiver.held is not None:
            held[id(receiver.held)] = index
            verdicts[index] = AUTHENTIC  # for now: until its crypto PDU says otherwise
            continue
        if decoded is None:
            error = receiver.last_error
            reason = error.reason if error is not None else None
            if reason in (RejectReason.MAC, RejectReason.UNLINKED):
                verdicts[index] = FAILED_MAC
            elif reason is RejectReason.FRESHNESS:
                verdicts[index] = STALE
            continue
        if receiver.linked is not None:
            verdicts[held.pop(id(receiver.linked))] = AUTHENTIC
            verdicts[index] = AUTHENTIC
        elif decoded.name in protocol.secured:
            verdicts[index] = AUTHENTIC
        else:
            verdicts[index] = UNAUTHENTICATED
        if decoded.name == tick:
            session.step = decoded.message.step_index  # type: ignore[attr-defined]
    for index in held.values():  # no crypto PDU came
        verdicts[index] = FAILED_MAC
    return verdicts


def write_verdicts(run_dir: Path, protocol: Protocol, auth: AuthConfig) -> Counter[str]:
    """``bus.auth`` of a run folder; returns the count of each verdict."""
    verdicts = verify_log(run_dir / "bus.log", protocol, auth)
    (run_dir / VERDICTS_FILE).write_text("".join(v + "\n" for v in verdicts))
    return Counter(verdicts)


def read_verdicts(run_dir: Path) -> list[str] | None:
    """The verdicts of a run folder's log (None: not verified, e.g. ``--no-auth``)."""
    path = Path(run_dir) / VERDICTS_FILE
    if not path.exists():
        return None
    return path.read_text().splitlines()
