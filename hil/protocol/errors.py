"""The errors of the protocol layer and the reasons a received frame is rejected."""

from __future__ import annotations

from enum import StrEnum

from hil.errors import HilError, UsageError


class ProtocolError(HilError):
    """Base of every protocol error."""


class DbcError(UsageError, ProtocolError):
    """The DBC file is missing or invalid, or uses what the codec does not support."""


class MessageTypeError(DbcError):
    """A typed message class (`hil.protocol.messages`) does not fit its DBC message.

    `message` is the DBC message name, `signal` the signal (or field) concerned, if any.
    """

    def __init__(self, message: str, signal: str | None, detail: str) -> None:
        self.message = message
        self.signal = signal
        where = message if signal is None else f"{message}.{signal}"
        super().__init__(f"{where}: {detail}")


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
    MAC = "mac"
    FRESHNESS = "freshness"
    UNLINKED = "crypto PDU without its authentic frame"
    NO_EPOCH = "unverifiable: no epoch yet"
    """A follower before its first authentic tick (started without the run's epoch)."""


class FrameError(ProtocolError):
    """A received frame that must be rejected; `reason` says why."""

    def __init__(self, reason: RejectReason, arbitration_id: int, detail: str) -> None:
        self.reason = reason
        self.arbitration_id = arbitration_id
        self.detail = detail
        super().__init__(f"frame 0x{arbitration_id:03X}: {reason.value}: {detail}")
