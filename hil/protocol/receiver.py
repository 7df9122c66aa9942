"""The stateful receiving end of the protocol: `Receiver`, one receiving node's checks and
counter state (never raises on a bad frame). The sending end is `hil.protocol.sender.Sender`."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

import can

from hil.protocol.codec import MessageCodec
from hil.protocol.dbc import MessageSpec
from hil.protocol.e2e import COUNTER_MODULO
from hil.protocol.errors import FrameError, RejectReason
from hil.protocol.messages import CanMessage, HilTick
from hil.protocol.protocol import Decoded, Protocol
from hil.protocol.secoc import Pending, Session, Verifier
from hil.protocol.secoc_layout import SecuredPdu

MAX_DELTA_COUNTER = 3
"""The largest alive-counter step a receiver takes by default (frames lost between)."""

FRAME_MEMO_LIMIT = 256
"""Entries of a shared decode memo (`Protocol.frame_memo`) before it starts again: many
steps of frames, which every receiver takes within its step."""
# how `Receiver.check` takes a watched message (its route)
_E2E_ONLY = "E2E only"
_IN_FRAME = "SecOC in its own frame"
_COLLECTION = "authentic frame of a secured I-PDU collection: held for its crypto PDU"
_CRYPTO_PDU = "cryptographic PDU of a collection"
PENDING_LIMIT = 64
"""Authentic frames of one collection message kept waiting for their crypto PDU: forged frames
between a real one and its crypto PDU must not push the real one out. On CAN an attacker with
the authentic frame's id wins the arbitration against the crypto PDU (a higher id) and can put
a burst of forged frames in between: 64 is about 15 ms of a 500 kbit/s bus full of them, more
than the collection's receive timeout allows before the real frame is missed anyway."""


@dataclass
class _CounterSync:
    last: int | None = None  # counter of the last accepted frame
    candidate: int | None = None  # log analysis only: the last out-of-sequence counter
    candidate_run: int = 0
    stale: int | None = None  # after a timeout: the counter before it, not taken again


@dataclass
class ReceiverStats:
    accepted: int = 0
    ignored: int = 0  # valid frames of messages this node does not receive
    lost: int = 0  # frames missed according to the alive counter
    rejected: Counter[RejectReason] = field(default_factory=Counter)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


class Receiver:
    """One receiving node's frame checks: length, CRC, alive counter, ranges.

    `accept` returns the decoded frame of a watched message, or None for a frame that is
    rejected (counted in `stats`, its error in `last_error` until the next `accept`), held
    (a collection's frame waiting for its crypto PDU) or not watched. A rejected frame never
    changes the counter state that later frames are judged against: a node resynchronises
    with a restarted sender only through `resync`, which it calls when the message has timed
    out. `resync_frames` = N is for log analysis (`hil decode`): there, N consecutive frames of
    a new sequence are taken as a restarted sender, a rule a replay of N old frames would pass,
    so a node never uses it.
    """

    def __init__(
        self,
        protocol: Protocol,
        watched: Iterable[str],
        *,
        max_delta_counter: int = MAX_DELTA_COUNTER,
        resync_frames: int | None = None,
        session: Session | None = None,
    ) -> None:
        """`session`: verify the SecOC MAC and freshness of authenticated messages (None:
        E2E only; a cryptographic PDU is then a message like any other)."""
        self.protocol = protocol
        self.watched = frozenset(watched)
        for name in self.watched:
            protocol.spec(name)
        if not 1 <= max_delta_counter < COUNTER_MODULO:
            raise ValueError(f"max_delta_counter must be 1..14, got {max_delta_counter}")
        self.max_delta_counter = max_delta_counter
        self.resync_frames = resync_frames
        self.stats = ReceiverStats()
        self.last_error: FrameError | None = None
        self._sync: dict[str, _CounterSync] = {}
        self.verifier = Verifier(session) if session is not None else None
        self._secured = protocol.secured if session is not None else {}
        self._crypto = protocol.crypto_by_id
        self._specs = protocol.specs
        self._memo = protocol.frame_memo
        #: log analysis (`hil.analysis.auth_verdicts`): the frame the last `accept` held, the held frame a
        #: crypto PDU authenticated, the held frames it rejected
        self.held: Pending | None = None
        self.linked: Pending | None = None
        self.dropped: list[Pending] = []
        # frame id -> (codec, SecOC PDU or None, how it is checked) of the watched messages:
        # `check`'s one lookup
        self._routes: dict[int, tuple[MessageCodec, SecuredPdu | None, str]] = {}
        for name in self.watched:
            codec = protocol.codec(name)
            spec = codec.spec
            pdu = self._secured.get(name)
            route: tuple[MessageCodec, SecuredPdu | None, str]
            if spec.authentic_id is not None and self.verifier is not None:
                route = (codec, self._crypto[spec.frame_id], _CRYPTO_PDU)
            elif pdu is None:
                route = (codec, None, _E2E_ONLY)
            else:
                route = (codec, pdu, _IN_FRAME if pdu.in_frame else _COLLECTION)
            self._routes[spec.frame_id] = route

    def resync(self, name: str, *, confirm: bool = False) -> None:
        """Forget the counter history of `name` (after a receive timeout: the sender may have
        restarted). `confirm`: the next frame is taken unless it repeats the last counter taken
        before the timeout, so a frozen alive counter stays rejected (it would otherwise pass
        once per timeout) while a restarted sender or the end of a loss is followed at once."""
        old = self._sync.pop(name, None)
        stale = None if old is None else old.stale if old.last is None else old.last
        if confirm and stale is not None:
            self._sync[name] = _CounterSync(stale=stale)
        if self.verifier is not None:
            self.verifier.resync(name)

    def accept(self, msg: can.Message) -> Decoded | None:
        self.held = self.linked = None
        self.last_error = None  # this frame's (a held or ignored frame is no rejection)
        if self.dropped:
            self.dropped = []
        try:
            return self.check(msg)
        except FrameError as exc:
            self.stats.rejected[exc.reason] += 1
            self.last_error = exc
            return None

    def check(self, msg: can.Message) -> Decoded | None:
        """Like `accept`, but raise `FrameError` for a rejected frame (not counted)."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            raise FrameError(
                RejectReason.NOT_CLASSIC, msg.arbitration_id, "not a classic data frame"
            )
        route = self._routes.get(msg.arbitration_id)
        if route is None:
            if self.protocol.codec_by_id(msg.arbitration_id) is None:
                raise FrameError(RejectReason.UNKNOWN_ID, msg.arbitration_id, "not in the DBC")
            self.stats.ignored += 1
            return None
        codec, pdu, kind = route
        spec = codec.spec
        if kind is _CRYPTO_PDU:
            if len(msg.data) != spec.length:
                codec.decode(msg.data)  # raises: wrong length
            return self._accept_crypto(pdu, msg)
        memo = self._memo
        if memo is None:
            message, counter = codec.decode(msg.data)
        else:  # the same frame object as another receiver's: decoded once
            hit = memo.get(id(msg))
            if hit is None or hit[0] is not msg:
                if len(memo) >= FRAME_MEMO_LIMIT:
                    memo.clear()
                hit = memo[id(msg)] = (msg, codec.decode(msg.data))
            message, counter = hit[1]
        fresh = None
        verifier = self.verifier
        if kind is _COLLECTION:  # wait for the crypto PDU: no state changes before it
            assert verifier is not None and pdu is not None  # a collection's route: a session
            if verifier.session.epoch is None and pdu.epoch_shift is None:
                raise FrameError(RejectReason.NO_EPOCH, spec.frame_id, spec.name)
            self._hold(verifier, pdu, msg, message, counter)
            return None
        if kind is _IN_FRAME:
            assert verifier is not None and pdu is not None  # an in-frame route: a session
            fresh = verifier.verify_in_frame(pdu, msg.data)
        if counter is not None:
            sync = self._sync.get(spec.name)
            if (  # in sequence: `_check_counter`'s common case
                sync is not None
                and sync.last is not None
                and 0 < (delta := (counter - sync.last) % COUNTER_MODULO) <= self.max_delta_counter
            ):
                if delta > 1:
                    self.stats.lost += delta - 1
                sync.last, sync.candidate, sync.candidate_run = counter, None, 0
            else:
                self._check_counter(spec, counter)
        if fresh is not None:
            assert verifier is not None and pdu is not None  # verified in its frame above
            verifier.commit(pdu, fresh)
        self.stats.accepted += 1
        return Decoded(spec.name, spec.frame_id, message, counter, msg.timestamp or 0.0)

    def _hold(
        self,
        verifier: Verifier,
        pdu: SecuredPdu,
        msg: can.Message,
        message: CanMessage,
        counter: int | None,
    ) -> None:
        pending = verifier.pending
        waiting = pending.get(pdu.name)
        if waiting is None:  # (not setdefault: that builds a list per frame)
            waiting = pending[pdu.name] = []
        elif waiting and pdu.epoch_shift is None and not verifier.session.ready:
            # no epoch yet (a follower before its join): what waited cannot be judged now, nor
            # later against a newer crypto PDU; only the newest frame waits
            self.stats.rejected[RejectReason.NO_EPOCH] += len(waiting)
            waiting.clear()
        self.held = Pending(bytes(msg.data), message, counter, msg.timestamp or 0.0)
        waiting.append(self.held)
        if len(waiting) > PENDING_LIMIT:  # the oldest never got a valid crypto PDU
            self.dropped.append(waiting.pop(0))
            self.stats.rejected[RejectReason.MAC] += 1

    def _drop_unsynced(self, verifier: Verifier, tick: SecuredPdu) -> None:
        """The frames that waited for their crypto PDU before the step was known."""
        for name, waiting in verifier.pending.items():
            if name != tick.name and waiting:
                self.stats.rejected[RejectReason.NO_EPOCH] += len(waiting)
                waiting.clear()

    def _accept_crypto(self, pdu: SecuredPdu | None, msg: can.Message) -> Decoded:
        """The authentic frame a crypto PDU authenticates (newest linked one whose MAC and
        freshness pass); the frames that waited before it are rejected (no valid MAC)."""
        verifier = self.verifier
        assert verifier is not None and pdu is not None  # a crypto PDU's route: a session
        crypto = bytes(msg.data)
        if not verifier.session.ready and pdu.epoch_shift is None:
            raise FrameError(RejectReason.NO_EPOCH, msg.arbitration_id, pdu.name)
        waiting = verifier.pending.get(pdu.name, [])
        links = verifier.links
        linked = [p for p in reversed(waiting) if links(pdu, crypto, p.data)]
        if not linked:
            raise FrameError(RejectReason.UNLINKED, msg.arbitration_id, f"{pdu.name}: no frame")
        error: FrameError | None = None
        for p in linked:
            step = None
            if pdu.epoch_shift is not None:  # the tick's crypto PDU: the tick's step
                assert isinstance(p.message, HilTick)
                step = p.message.step_index
            try:
                fresh, epoch = verifier.verify_crypto(pdu, crypto, p.data, step)
            except FrameError as exc:
                error = exc
                continue
            self.linked = p  # authentic (log analysis), whatever its alive counter says
            if p.counter is not None:
                try:
                    self._check_counter(self._specs[pdu.name], p.counter)
                except FrameError:  # judged by its counter; a tick waits on (a new sequence)
                    if pdu.epoch_shift is None:
                        waiting.remove(p)
                    raise
            synced = verifier.session.synced
            verifier.commit(pdu, fresh, epoch)
            if not synced:  # the first tick of a joined follower: what waited is unjudgeable
                self._drop_unsynced(verifier, pdu)
            i = waiting.index(p)
            if i:  # (before the first tick of a join: unjudgeable, not forged)
                self.stats.rejected[RejectReason.MAC if synced else RejectReason.NO_EPOCH] += i
                self.dropped.extend(waiting[:i])
            del waiting[: i + 1]
            self.stats.accepted += 1
            return Decoded(pdu.name, pdu.frame_id, p.message, p.counter, p.timestamp)
        assert error is not None
        raise error

    def _check_counter(self, spec: MessageSpec, counter: int) -> None:
        sync = self._sync.get(spec.name)
        if sync is None:  # (not setdefault: that builds a _CounterSync per frame)
            sync = self._sync[spec.name] = _CounterSync()
        if sync.last is None:
            if counter == sync.stale:
                raise FrameError(
                    RejectReason.COUNTER_REPEATED,
                    spec.frame_id,
                    f"{spec.name}: counter {counter} again after a timeout (frozen?)",
                )
            sync.last, sync.stale = counter, None
            return
        delta = (counter - sync.last) % COUNTER_MODULO
        if delta == 0:
            raise FrameError(
                RejectReason.COUNTER_REPEATED,
                spec.frame_id,
                f"{spec.name}: counter {counter} again",
            )
        if delta <= self.max_delta_counter:
            self.stats.lost += delta - 1
            sync.last, sync.candidate, sync.candidate_run = counter, None, 0
            return
        # Out of sequence: a replayed old frame or a restarted sender.
        if (
            self.resync_frames is not None
            and sync.candidate is not None
            and (counter - sync.candidate) % COUNTER_MODULO == 1
        ):
            sync.candidate_run += 1
        else:
            sync.candidate_run = 1
        sync.candidate = counter
        if self.resync_frames is not None and sync.candidate_run >= self.resync_frames:
            sync.last, sync.candidate, sync.candidate_run = counter, None, 0
            return
        raise FrameError(
            RejectReason.COUNTER_SEQUENCE,
            spec.frame_id,
            f"{spec.name}: counter {counter} after {sync.last} (delta {delta} > {self.max_delta_counter})",
        )
