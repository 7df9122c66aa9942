"""The CAN protocol of clutch-hil: the DBC (loaded once with cantools) plus AUTOSAR E2E profile 1.

`Protocol` is stateless: strict encode and checked decode of one frame by message name or id.
`Sender` adds the alive counters of one transmitting node; `Receiver` holds the counter state of
one receiving node, counts rejections by reason and never raises on a bad frame.

E2E profile 1 (the `autosar-e2e` package): CRC-8 SAE J1850 in byte 0 over the 16-bit data id
(mode BOTH) and bytes 1..DLC-1; the alive counter 0..14 in the low nibble of byte 1. A message is
protected when the DBC gives it the attribute ``E2EDataId``.
"""

from __future__ import annotations

import math
import os
import sys
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import can
import cantools
from cantools.database.can import Database
from e2e.p01 import e2e_p01_check, e2e_p01_protect

E2E_COUNTER_MODULO = 15  # profile 1 counts 0..14; 15 is invalid


def default_dbc_path() -> Path:
    """The DBC: ``$CLUTCH_HIL_DBC``, else ``dbc/`` of the source tree, else the installed copy."""
    env = os.environ.get("CLUTCH_HIL_DBC")
    if env:
        return Path(env)
    source = Path(__file__).resolve().parents[1] / "dbc" / "clutch_hil.dbc"
    if source.is_file():
        return source
    return Path(sys.prefix) / "share" / "clutch-hil" / "dbc" / "clutch_hil.dbc"


class ProtocolError(Exception):
    """Base of every protocol error."""


class DbcError(ProtocolError):
    """The DBC file is missing or invalid."""


class EncodeError(ProtocolError):
    """Signals that cannot be encoded: unknown message or signal, missing, not finite, out of range."""


class RejectReason(StrEnum):
    UNKNOWN_ID = "unknown id"
    NOT_CLASSIC = "extended, remote, error or FD frame"
    LENGTH = "wrong length"
    CRC = "CRC error"
    COUNTER_REPEATED = "repeated alive counter"
    COUNTER_SEQUENCE = "alive counter out of sequence"
    RANGE = "value out of range"


class FrameError(ProtocolError):
    """A received frame that must be rejected; `reason` says why."""

    def __init__(self, reason: RejectReason, arbitration_id: int, detail: str) -> None:
        self.reason = reason
        self.arbitration_id = arbitration_id
        self.detail = detail
        super().__init__(f"frame 0x{arbitration_id:03X}: {reason.value}: {detail}")


@dataclass(frozen=True)
class MessageSpec:
    """What the DBC says about one message."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float | None
    e2e_data_id: int | None
    senders: tuple[str, ...]
    receivers: tuple[str, ...]


@dataclass(frozen=True)
class Decoded:
    """A frame that passed every check: physical signal values (enumerations as integers)."""

    name: str
    frame_id: int
    signals: dict[str, float]
    timestamp: float = 0.0


class Protocol:
    """The DBC protocol. Load once, then `encode`/`decode` frames by name or id."""

    def __init__(self, dbc_path: str | os.PathLike[str] | None = None) -> None:
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        try:
            self.database: Database = cantools.database.load_file(str(path), strict=True)
        except FileNotFoundError as exc:
            raise DbcError(f"DBC file not found: {path}") from exc
        except Exception as exc:  # cantools raises several parser errors
            raise DbcError(f"cannot load DBC {path}: {exc}") from exc
        self.dbc_path = path
        self.specs: dict[str, MessageSpec] = {}
        for msg in self.database.messages:
            attributes = msg.dbc.attributes if msg.dbc else {}
            data_id = attributes["E2EDataId"].value if "E2EDataId" in attributes else None
            self.specs[msg.name] = MessageSpec(
                name=msg.name,
                frame_id=msg.frame_id,
                length=msg.length,
                cycle_time_s=msg.cycle_time / 1000.0 if msg.cycle_time else None,
                e2e_data_id=int(data_id) if data_id else None,
                senders=tuple(msg.senders),
                receivers=tuple(sorted(msg.receivers)),
            )
        self._by_id = {spec.frame_id: spec for spec in self.specs.values()}

    # -- lookup -------------------------------------------------------------------------------
    def spec(self, name: str) -> MessageSpec:
        try:
            return self.specs[name]
        except KeyError:
            raise EncodeError(f"unknown message {name!r}") from None

    def spec_by_id(self, frame_id: int) -> MessageSpec | None:
        return self._by_id.get(frame_id)

    def received_by(self, node: str) -> list[str]:
        """Names of the messages that the DBC lists `node` as a receiver of."""
        return [s.name for s in self.specs.values() if node in s.receivers]

    def sent_by(self, node: str) -> list[str]:
        return [s.name for s in self.specs.values() if node in s.senders]

    # -- encode -------------------------------------------------------------------------------
    def encode(self, name: str, signals: Mapping[str, float], counter: int = 0) -> bytes:
        """Encode `signals` of message `name` strictly; E2E messages get `counter` and the CRC.

        Every signal except CRC and AliveCounter must be given, finite and within the DBC range.
        """
        spec = self.spec(name)
        message = self.database.get_message_by_name(name)
        values = dict(signals)
        known = {s.name for s in message.signals}
        unknown = sorted(set(values) - known)
        if unknown:
            raise EncodeError(f"{name}: unknown signal(s) {', '.join(unknown)}")
        for key, value in values.items():
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise EncodeError(f"{name}.{key}: value {value!r} is not a finite number")
        if spec.e2e_data_id is not None:
            if not 0 <= counter < E2E_COUNTER_MODULO:
                raise EncodeError(f"{name}: alive counter {counter} outside 0..14")
            values["CRC"] = 0
            values["AliveCounter"] = counter
        try:
            data = bytearray(message.encode(values, strict=True, padding=False))
        except cantools.database.EncodeError as exc:
            raise EncodeError(str(exc)) from None
        if spec.e2e_data_id is not None:
            e2e_p01_protect(data, spec.e2e_data_id, increment_counter=False)
        return bytes(data)

    def saturate(self, name: str, signals: Mapping[str, float]) -> dict[str, float]:
        """`signals` limited to the DBC range of each signal, as a sensor or a truth logger saturates."""
        message = self.database.get_message_by_name(name)
        out = dict(signals)
        for sig in message.signals:
            if sig.name in out and sig.minimum is not None and sig.maximum is not None:
                out[sig.name] = min(max(out[sig.name], sig.minimum), sig.maximum)
        return out

    # -- decode -------------------------------------------------------------------------------
    def decode(self, frame_id: int, data: bytes, *, decode_choices: bool = False) -> Decoded:
        """Check length, CRC and ranges of one frame and decode it; raise `FrameError` if bad.

        The alive counter sequence is checked by `Receiver`, which has the state for it.
        """
        spec = self._by_id.get(frame_id)
        if spec is None:
            raise FrameError(RejectReason.UNKNOWN_ID, frame_id, "not in the DBC")
        if len(data) != spec.length:
            raise FrameError(
                RejectReason.LENGTH,
                frame_id,
                f"{spec.name} has {len(data)} bytes, expected {spec.length}",
            )
        if spec.e2e_data_id is not None and not e2e_p01_check(bytearray(data), spec.e2e_data_id):
            raise FrameError(RejectReason.CRC, frame_id, f"{spec.name}: CRC-8 mismatch")
        message = self.database.get_message_by_frame_id(frame_id)
        signals = message.decode(bytes(data), decode_choices=decode_choices, scaling=True)
        for sig in message.signals:
            value = signals[sig.name]
            if isinstance(value, str) or hasattr(value, "name"):  # a choice name
                continue
            tol = abs(sig.scale) / 2
            if (sig.minimum is not None and value < sig.minimum - tol) or (
                sig.maximum is not None and value > sig.maximum + tol
            ):
                raise FrameError(
                    RejectReason.RANGE,
                    frame_id,
                    f"{spec.name}.{sig.name} = {value} outside [{sig.minimum}, {sig.maximum}]",
                )
        return Decoded(spec.name, frame_id, signals)


class Sender:
    """One transmitting node: encodes frames with its own alive counters."""

    def __init__(self, protocol: Protocol) -> None:
        self.protocol = protocol
        self._counters: dict[str, int] = {}

    def message(self, name: str, signals: Mapping[str, float]) -> can.Message:
        spec = self.protocol.spec(name)
        counter = self._counters.get(name, 0)
        data = self.protocol.encode(name, signals, counter)
        if spec.e2e_data_id is not None:
            self._counters[name] = (counter + 1) % E2E_COUNTER_MODULO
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
        if not 1 <= max_delta_counter < E2E_COUNTER_MODULO:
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
        spec = self.protocol.spec_by_id(msg.arbitration_id)
        if spec is None:
            raise FrameError(RejectReason.UNKNOWN_ID, msg.arbitration_id, "not in the DBC")
        if spec.name not in self.watched:
            self.stats.ignored += 1
            return None
        decoded = self.protocol.decode(msg.arbitration_id, bytes(msg.data))
        if spec.e2e_data_id is not None:
            self._check_counter(spec, int(decoded.signals["AliveCounter"]))
        self.stats.accepted += 1
        return Decoded(decoded.name, decoded.frame_id, decoded.signals, msg.timestamp or 0.0)

    def _check_counter(self, spec: MessageSpec, counter: int) -> None:
        sync = self._sync.setdefault(spec.name, _CounterSync())
        if sync.last is None:
            sync.last = counter
            return
        delta = (counter - sync.last) % E2E_COUNTER_MODULO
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
            and (counter - sync.candidate) % E2E_COUNTER_MODULO == 1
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
