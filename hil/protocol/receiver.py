"""Stateful ends of the protocol: `Sender` (the alive counters of one transmitting node) and
`Receiver` (one receiving node's checks and counter state; never raises on a bad frame)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from hil.messages import CanMessage
from hil.protocol.dbc import MessageSpec
from hil.protocol.e2e import COUNTER_MODULO
from hil.protocol.errors import FrameError, RejectReason
from hil.protocol.protocol import Decoded, Protocol


class Sender:
    """One transmitting node: encodes frames with its own alive counters."""

    def __init__(self, protocol: Protocol) -> None:
        self.protocol = protocol
        self._counters: dict[str, int] = {}
        self.fault_hook: Any = None
        """Sender-side fault injection (`hil.faults.sender.SenderFaults`), None without faults:
        ``before_encode(codec, values, counter) -> (values, counter)`` sees the values and the
        alive counter, ``after_e2e(codec, data) -> data`` the protected bytes (before any
        authentication is added: a faulted frame is still authentic)."""

    def message(
        self,
        message: CanMessage | str,
        signals: Mapping[str, Any] | None = None,
        *,
        saturate: bool = False,
    ) -> can.Message:
        """The frame of a typed message, or of message `name` with DBC `signals`.

        `saturate` limits every value to its DBC range (sensors and logs; commands must not).
        """
        if isinstance(message, str):
            codec = self.protocol.codec(message)
            values = codec.values_of(signals or {})
        else:
            codec = self.protocol.codec_of(message)
            values = codec.field_values(message)
        spec = codec.spec
        counter = next_counter = self._counters.get(spec.name, 0)
        hook = self.fault_hook
        if hook is not None:
            values, counter = hook.before_encode(codec, values, counter)
        data = codec.encode(values, counter, saturate)
        if hook is not None:
            data = hook.after_e2e(codec, data)
        if spec.e2e_data_id is not None:
            self._counters[spec.name] = (next_counter + 1) % COUNTER_MODULO
        return can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False)


@dataclass
class _CounterSync:
    last: int | None = None  # counter of the last accepted frame
    candidate: int | None = None  # log analysis only: the last out-of-sequence counter
    candidate_run: int = 0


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
    rejected (counted in `stats`, remembered in `last_error`) or not watched. A rejected frame
    never changes the counter state that later frames are judged against: a node resynchronises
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
        max_delta_counter: int = 3,
        resync_frames: int | None = None,
    ) -> None:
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

    def resync(self, name: str) -> None:
        """Forget the counter history of `name` (after a receive timeout: the sender may have restarted)."""
        self._sync.pop(name, None)

    def accept(self, msg: can.Message) -> Decoded | None:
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
        codec = self.protocol.codec_by_id(msg.arbitration_id)
        if codec is None:
            raise FrameError(RejectReason.UNKNOWN_ID, msg.arbitration_id, "not in the DBC")
        spec = codec.spec
        if spec.name not in self.watched:
            self.stats.ignored += 1
            return None
        message, counter = codec.decode(msg.data)
        if counter is not None:
            self._check_counter(spec, counter)
        self.stats.accepted += 1
        return Decoded(spec.name, spec.frame_id, message, counter, msg.timestamp or 0.0)

    def _check_counter(self, spec: MessageSpec, counter: int) -> None:
        sync = self._sync.setdefault(spec.name, _CounterSync())
        if sync.last is None:
            sync.last = counter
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
