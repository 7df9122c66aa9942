"""The CAN protocol of clutch-hil: the DBC (loaded once with cantools) plus AUTOSAR E2E profile 1.

`Protocol` is stateless: strict encode and checked decode of one frame by message name, id or
typed message (`hil.protocol.messages`, checked against the DBC at load). `Sender` adds the alive
counters of one transmitting node; `Receiver` holds the counter state of one receiving node,
counts rejections by reason and never raises on a bad frame.

Modules: `dbc` (loading, `MessageSpec`), `binding` (typed classes checked against the DBC),
`codec` (the precompiled codec of one message), `e2e` (profile 1), `protocol` (`Protocol`,
`Decoded`), `sender` (`Sender`), `receiver` (`Receiver`), `errors`.

E2E profile 1: CRC-8 SAE J1850 in byte 0 over the 16-bit data id (mode BOTH) and bytes
1..DLC-1; the alive counter 0..14 in the low nibble of byte 1. A message is protected when the
DBC gives it the attribute ``E2EDataId``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names below, resolved on first use (light for the CLI's start-up)
    from hil.protocol.codec import MessageCodec, SignalLayout
    from hil.protocol.dbc import MessageSpec, default_dbc_path
    from hil.protocol.e2e import COUNTER_MODULO as E2E_COUNTER_MODULO
    from hil.protocol.errors import (
        DbcError,
        EncodeError,
        FrameError,
        MessageTypeError,
        ProtocolError,
        RejectReason,
    )
    from hil.protocol.protocol import Decoded, Protocol
    from hil.protocol.receiver import Receiver, ReceiverStats
    from hil.protocol.sender import Sender

_WHERE = {
    "MessageCodec": "codec",
    "SignalLayout": "codec",
    "MessageSpec": "dbc",
    "default_dbc_path": "dbc",
    "DbcError": "errors",
    "EncodeError": "errors",
    "FrameError": "errors",
    "MessageTypeError": "errors",
    "ProtocolError": "errors",
    "RejectReason": "errors",
    "Decoded": "protocol",
    "Protocol": "protocol",
    "Receiver": "receiver",
    "ReceiverStats": "receiver",
    "Sender": "sender",
}


def __getattr__(name: str) -> Any:
    if name == "E2E_COUNTER_MODULO":
        return importlib.import_module("hil.protocol.e2e").COUNTER_MODULO
    if name in _WHERE:
        return getattr(importlib.import_module(f"hil.protocol.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hil.protocol' has no attribute {name!r}")


__all__ = [
    "E2E_COUNTER_MODULO",
    "DbcError",
    "Decoded",
    "EncodeError",
    "FrameError",
    "MessageCodec",
    "MessageSpec",
    "MessageTypeError",
    "Protocol",
    "ProtocolError",
    "Receiver",
    "ReceiverStats",
    "RejectReason",
    "Sender",
    "SignalLayout",
    "default_dbc_path",
]
