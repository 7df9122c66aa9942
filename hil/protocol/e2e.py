"""AUTOSAR E2E profile 1 as the DBC uses it: CRC-8 SAE J1850 in byte 0 over the 16-bit data id
(mode BOTH) and bytes 1..DLC-1, the alive counter 0..14 in the low nibble of byte 1.

The CRC is the `autosar-e2e` package's (a C extension, so no table of our own). `protect` calls
its CRC-8 positionally over the data id and bytes 1..DLC-1, what ``e2e_p01_protect`` (mode
BOTH, counter not incremented) computes: that function's keyword-only arguments cost more to
parse than the CRC itself (tests/test_codec.py compares the two).
"""

from __future__ import annotations

from cantools.database.can import Message
from e2e.crc import calculate_crc8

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


CRC_START = 0xFF
CRC_XOR = 0xFF
"""Profile 1's CRC: `calculate_crc8` continued from CRC_START (not a first call) over the data
id (low byte first) and bytes 1..DLC-1, then XORed with CRC_XOR."""


def data_id_bytes(data_id: int) -> bytes:
    """The data id as the CRC covers it first (mode BOTH: low byte, high byte)."""
    return data_id.to_bytes(2, "little")


def protect(data: bytearray, data_id: int) -> None:
    """Write the CRC into byte 0 of `data` (the counter is already in byte 1)."""
    data[0] = calculate_crc8(data_id_bytes(data_id) + data[1:], CRC_START, False) ^ CRC_XOR


def counter_of(data: bytes | bytearray) -> int:
    return data[1] & 0x0F
