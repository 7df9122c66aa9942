"""AUTOSAR E2E profile 1 as the DBC uses it: CRC-8 SAE J1850 in byte 0 over the 16-bit data id
(mode BOTH) and bytes 1..DLC-1, the alive counter 0..14 in the low nibble of byte 1.

The CRC is the `autosar-e2e` package's (a C extension: about 0.4 us to protect and 0.2 us to
check an 8-byte frame on the rig's machine, so no table of our own).
"""

from __future__ import annotations

from cantools.database.can import Message
from e2e.p01 import e2e_p01_check, e2e_p01_protect

from hil.protocol.errors import DbcError

COUNTER_MODULO = 15  # profile 1 counts 0..14; 15 is invalid
CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "AliveCounter"
E2E_SIGNALS = frozenset({CRC_SIGNAL, COUNTER_SIGNAL})
COUNTER_SHIFT = 8  # low nibble of byte 1
_LAYOUT = {CRC_SIGNAL: (0, 8), COUNTER_SIGNAL: (COUNTER_SHIFT, 4)}


def check_layout(message: Message) -> None:
    """A protected message must have CRC at bits 0..7 and AliveCounter at 8..11 (profile 1)."""
    signals = {s.name: s for s in message.signals}
    for name, (start, length) in _LAYOUT.items():
        sig = signals.get(name)
        if sig is None or (sig.start, sig.length, sig.byte_order) != (
            start,
            length,
            "little_endian",
        ):
            raise DbcError(
                f"{message.name}: E2E profile 1 needs signal {name} at {start}|{length}@1+"
            )


def protect(data: bytearray, data_id: int) -> None:
    """Write the CRC into byte 0 of `data` (the counter is already in byte 1)."""
    e2e_p01_protect(data, data_id, increment_counter=False)


def crc_ok(data: bytearray, data_id: int) -> bool:
    return e2e_p01_check(data, data_id)


def counter_of(data: bytes | bytearray) -> int:
    return data[1] & 0x0F
