"""Authenticity of a recorded log: the verdict of every frame, beside ``bus.log``.

The recorder of `hil run` and `hil sim` holds every sender's key; at the end of the run it
verifies the log as a receiver would (`verify_log`: MAC and freshness of each authenticated
frame, a secured I-PDU collection's authentic frame with its crypto PDU, the epoch from the
first authentic tick) and writes ``bus.auth``: one line per frame of ``bus.log``, in its
order, with one of the `VERDICTS`. `hil report` computes its figures from the frames that are
not forged or replayed (`hil.analysis.decode.decode_log` with `verdicts`); `hil decode --key-file`
verifies a log by itself.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import overload

import can

from hil.analysis.decode import FORGED, LogProblem, LogReadError, iter_frames
from hil.protocol import Protocol, Receiver, RejectReason
from hil.protocol.errors import FrameError
from hil.protocol.messages import HilTick
from hil.protocol.secoc import SUB_BITS, AuthConfig, KeyRing, Verifier, auth_data
from hil.protocol.secoc_layout import MAC_BITS
from hil.protocol.timebase import TICK
from hil.runfolder import provenance

VERDICTS_FILE = "bus.auth"
AUTHENTIC = "authentic"
FAILED_MAC = "failed MAC"
STALE = "stale"
UNAUTHENTICATED = "not authenticated"
REJECTED = "rejected"


class BadVerdicts(LogReadError):
    """A ``bus.auth`` that is not one verdict per line."""


COUNTER_REASONS = (RejectReason.COUNTER_SEQUENCE, RejectReason.COUNTER_REPEATED)
"""Not judged by its MAC: bad length, CRC, range or alive counter (the E2E checks)."""
VERDICTS = (AUTHENTIC, FAILED_MAC, STALE, UNAUTHENTICATED, REJECTED)
assert frozenset({FAILED_MAC, STALE}) == FORGED  # the frames that never enter a figure
_CODES = {verdict: code for code, verdict in enumerate(VERDICTS)}


class Verdicts(Sequence[str]):
    """One verdict per frame of a log, in its order, stored as a byte each (an hour's log has
    millions of frames)."""

    def __init__(self, verdicts: Iterable[str] = ()) -> None:
        self._codes = bytearray(_CODES[v] for v in verdicts)

    def append(self, verdict: str) -> None:
        self._codes.append(_CODES[verdict])

    def __setitem__(self, index: int, verdict: str) -> None:
        self._codes[index] = _CODES[verdict]

    @overload
    def __getitem__(self, index: int) -> str: ...
    @overload
    def __getitem__(self, index: slice) -> list[str]: ...
    def __getitem__(self, index: int | slice) -> str | list[str]:
        if isinstance(index, slice):
            return [VERDICTS[c] for c in self._codes[index]]
        return VERDICTS[self._codes[index]]

    def __len__(self) -> int:
        return len(self._codes)

    def __iter__(self) -> Iterator[str]:
        return map(VERDICTS.__getitem__, self._codes)

    def __contains__(self, verdict: object) -> bool:
        return verdict in _CODES and _CODES[verdict] in self._codes

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Sequence) and list(self) == list(other)

    def counts(self) -> Counter[str]:
        return Counter(
            {
                VERDICTS[c]: n
                for c, n in enumerate(map(self._codes.count, range(len(VERDICTS))))
                if n
            }
        )


class LogVerifier:
    """Judges frames in log order as a receiver of every message would; `verdicts` grows by one
    per frame (a collection's authentic frame is judged when its crypto PDU comes)."""

    def __init__(self, protocol: Protocol, auth: AuthConfig) -> None:
        self.protocol = protocol
        self.session = auth.session()
        self.receiver = Receiver(protocol, protocol.specs, resync_frames=2, session=self.session)
        self.verdicts = Verdicts()
        self._held: dict[int, int] = {}  # id(Pending) -> index of its frame
        self._judged = {p.frame_id for p in protocol.secured.values()} | set(protocol.crypto_by_id)

    def judge(self, msg: can.Message) -> None:
        verdicts, receiver, held = self.verdicts, self.receiver, self._held
        if msg.arbitration_id not in self._judged:  # no SecOC: nothing to verify
            verdicts.append(UNAUTHENTICATED)
            return
        index = len(verdicts)
        verdicts.append(REJECTED)
        decoded = receiver.accept(msg)
        for p in receiver.dropped:  # waited for a crypto PDU that never verified
            if (i := held.pop(id(p), None)) is not None:
                verdicts[i] = FAILED_MAC
        if receiver.held is not None:
            held[id(receiver.held)] = index
            verdicts[index] = AUTHENTIC  # for now: until its crypto PDU says otherwise
            return
        if decoded is None:
            error = receiver.last_error
            reason = error.reason if error is not None else None
            if reason in COUNTER_REASONS and msg.arbitration_id in self._judged:
                # the MAC and the freshness passed (they come first): authentic; its alive
                # counter is the E2E check's business (`hil.analysis.decode` counts it)
                verdicts[index] = AUTHENTIC
                if receiver.linked is not None:
                    if (i := held.pop(id(receiver.linked), None)) is not None:
                        verdicts[i] = AUTHENTIC
            elif reason in (RejectReason.MAC, RejectReason.UNLINKED, RejectReason.NO_EPOCH):
                verdicts[index] = FAILED_MAC
            elif reason is RejectReason.FRESHNESS:
                verdicts[index] = STALE
            return
        if receiver.linked is not None:
            if (i := held.pop(id(receiver.linked), None)) is not None:
                verdicts[i] = AUTHENTIC
            verdicts[index] = AUTHENTIC
        elif decoded.name in self.protocol.secured:
            verdicts[index] = AUTHENTIC
        else:
            verdicts[index] = UNAUTHENTICATED
        if decoded.name == TICK:
            message = decoded.message
            assert isinstance(message, HilTick)  # the tick binds to its class (`bind_all`)
            self.session.step = message.step_index

    def finish(self) -> Verdicts:
        """The verdicts; an authentic frame still waiting for its crypto PDU has none: failed."""
        for index in self._held.values():
            self.verdicts[index] = FAILED_MAC
        self._held.clear()
        return self.verdicts

    def write(self, run_dir: Path) -> Counter[str]:
        """``bus.auth`` of a run folder; returns the count of each verdict."""
        verdicts = self.finish()
        with (Path(run_dir) / VERDICTS_FILE).open("w") as out:
            out.writelines(v + "\n" for v in verdicts)
        return verdicts.counts()


def verify_log(path: str | os.PathLike[str], protocol: Protocol, auth: AuthConfig) -> Verdicts:
    """The verdict of every frame of the log at `path`, in log order. Without the run's epoch
    (`hil decode --key-file`), a first pass takes the epoch that the most ticks authenticate
    (`tick_epochs`), so that the plant's frames before the first tick are judged too."""
    if auth.epoch is None:
        epochs = tick_epochs(path, protocol, auth)
        if epochs:
            auth = AuthConfig(auth.keys, epochs.most_common(1)[0][0], auth.memo)
    return _verify(path, LogVerifier(protocol, auth)).finish()


def tick_epochs(path: str | os.PathLike[str], protocol: Protocol, auth: AuthConfig) -> Counter[int]:
    """How many ticks of the log each epoch authenticates (a HIL_Tick and the HIL_TickAuth
    after it that links it, its MAC valid under the epoch it announces). The run's epoch is
    the most common: a replayed tick of an earlier run with the same key (another epoch)
    before the run's first tick does not decide the verdicts of the whole log."""
    pdu = protocol.secured.get(TICK)
    out: Counter[int] = Counter()
    if pdu is None or pdu.sender not in auth.keys or pdu.epoch_shift is None:
        return out
    keys = KeyRing({pdu.sender: auth.keys[pdu.sender]})
    tick: bytes | None = None
    for _where, item in iter_frames(path):
        if isinstance(item, LogProblem) or item.is_extended_id:
            continue
        if item.arbitration_id == pdu.frame_id:
            try:
                decoded = protocol.decode(pdu.frame_id, bytes(item.data))
            except FrameError:
                tick = None
                continue
            message = decoded.message
            assert isinstance(message, HilTick)  # the tick binds to its class (`bind_all`)
            tick, step = bytes(item.data), message.step_index
        elif item.arbitration_id == pdu.crypto_id and tick is not None:
            crypto = bytes(item.data)
            if len(crypto) != pdu.crypto_length or not Verifier.links(pdu, crypto, tick):
                continue
            x = int.from_bytes(crypto, "little")
            epoch = (x >> pdu.epoch_shift) & 0xFFFFFFFF
            counter = step << SUB_BITS | (x >> pdu.fv_shift) & ((1 << SUB_BITS) - 1)
            tag = (x >> pdu.mac_shift) & ((1 << MAC_BITS) - 1)
            if keys.mac(pdu.sender, auth_data(pdu, tick[1:], epoch << 32 | counter)) == tag:
                out[epoch] += 1
    return out


def _verify(path: str | os.PathLike[str], verifier: LogVerifier) -> LogVerifier:
    for _where, item in iter_frames(path):
        if not isinstance(item, LogProblem):
            verifier.judge(item)
    return verifier


def write_verdicts(run_dir: Path, protocol: Protocol, auth: AuthConfig) -> Counter[str]:
    """``bus.auth`` of a run folder; returns the count of each verdict."""
    return _verify(run_dir / "bus.log", LogVerifier(protocol, auth)).write(run_dir)


def read_verdicts(run_dir: Path) -> Verdicts | None:
    """The verdicts of a run folder's log (None: not verified, e.g. ``--no-auth``), streamed.
    Raises `BadVerdicts` for a line that is not one of the `VERDICTS`."""
    path = Path(run_dir) / VERDICTS_FILE
    if not path.exists():
        return None
    verdicts = Verdicts()
    with path.open() as lines:
        for number, line in enumerate(lines, start=1):
            verdict = line.rstrip("\n")
            if verdict not in _CODES:
                raise BadVerdicts(f"{path}: line {number}: {verdict[:40]!r} is not a verdict")
            verdicts.append(verdict)
    return verdicts


def authentication_summary(run_dir: Path, verdicts: Verdicts | None) -> dict[str, object]:
    """``metrics.json`` ``authentication``: on or off (``provenance.json``) and, when the log was
    verified, the count of each verdict (its figures use the authentic frames only)."""
    try:
        state = provenance.read(Path(run_dir))["run"]["authentication"]
    except (OSError, KeyError, ValueError):
        state = "unknown (no provenance.json)"
    out: dict[str, object] = {"state": state, "verified": verdicts is not None}
    if verdicts is not None:
        out["verdicts"] = dict(sorted(verdicts.counts().items()))
    else:
        out["note"] = "MACs not verified: no bus.auth (a --no-auth run, or a log without keys)"
    return out
