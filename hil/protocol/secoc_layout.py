"""Where the SecOC authentication sits in the DBC (no cryptography here: `hil.protocol.secoc`).

Two forms, both read from the DBC when the protocol loads:

- **in frame**: an E2E-protected message with the signals ``Freshness`` and ``Mac`` in its own
  free bytes (TCU_ClutchCmd, TCU_EngineTorqueReq: Freshness 32|8, Mac 40|24);
- **secured I-PDU collection**: an E2E-protected authentic message and a cryptographic PDU
  whose ``SecOCAuthenticId`` attribute names it, carrying the message link (``LinkCounter``,
  the authentic frame's alive counter, and ``LinkCrc``, its CRC byte), ``Freshness`` and
  ``Mac``; the tick's (HIL_TickAuth) carries the run's ``Epoch`` instead of ``LinkCrc``.

The MAC covers the data id (the authentic message's ``E2EDataId``), the signal bytes (bytes
1..DLC-1 of the authentic frame with the Freshness and Mac bits as zero: not the CRC byte, not
the MAC) and the full freshness value; the E2E CRC is computed last.
"""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Database, Message

from hil.protocol.dbc import MessageSpec
from hil.protocol.errors import DbcError
from hil.protocol.timebase import TICK

FRESHNESS_SIGNAL = "Freshness"
MAC_SIGNAL = "Mac"
EPOCH_SIGNAL = "Epoch"
SECOC_SIGNALS = frozenset({FRESHNESS_SIGNAL, MAC_SIGNAL, EPOCH_SIGNAL})
"""Set by the protocol, never values of a typed message (like CRC and AliveCounter)."""
LINK_COUNTER = "LinkCounter"
LINK_CRC = "LinkCrc"
MAC_BITS = 24
STEP_SIGNAL = "StepIndex"


@dataclass(frozen=True)
class SecuredPdu:
    """One authenticated message: where its freshness and MAC are, who may sign it."""

    name: str
    frame_id: int
    data_id: int
    sender: str
    length: int
    crypto_name: str | None  # None: authenticated in its own frame
    crypto_id: int | None
    crypto_length: int
    fv_shift: int  # in the frame that carries them (the authentic one, or the crypto PDU)
    fv_bits: int
    mac_shift: int
    epoch_shift: int | None  # the tick's crypto PDU only
    link_crc_shift: int | None
    link_counter_shift: int = 0

    @property
    def in_frame(self) -> bool:
        return self.crypto_name is None

    @property
    def auth_mask(self) -> int:
        """The bits of the freshness and the MAC in an in-frame authenticated message."""
        return ((1 << self.fv_bits) - 1) << self.fv_shift | ((1 << MAC_BITS) - 1) << self.mac_shift


NONCE_SIGNAL = "Nonce"
NODE_SIGNAL = "Node"


def is_join(signals: set[str]) -> bool:
    """A message of the SecOC join (`hil.protocol.join`): a challenge carries a ``Nonce``, the
    plant's answer a ``Node`` and an ``Epoch`` (and no ``SecOCAuthenticId``: not a crypto PDU)."""
    return NONCE_SIGNAL in signals or {NODE_SIGNAL, EPOCH_SIGNAL} <= signals


def _signal(message: Message, name: str, length: int | None = None) -> int:
    """Where signal `name` starts in the frame read as a little-endian integer. The MAC is
    AUTOSAR's truncated authenticator, its bytes in order (MSB first): big-endian and byte
    aligned (since protocol 1.9: the same bytes on the wire as the little-endian field of 1.8,
    read as the number AUTOSAR and cantools' ARXML reader read them); the others little-endian."""
    for sig in message.signals:
        if sig.name != name:
            continue
        if length is not None and sig.length != length:
            raise DbcError(f"{message.name}.{name}: SecOC needs {length} bits")
        if sig.is_signed:
            raise DbcError(f"{message.name}.{name}: SecOC signals are unsigned")
        if sig.byte_order == "little_endian":
            return sig.start
        if name != MAC_SIGNAL or sig.start % 8 != 7 or sig.length % 8:
            raise DbcError(
                f"{message.name}.{name}: a big-endian SecOC signal is the Mac, in whole bytes"
            )
        return (sig.start // 8) * 8
    raise DbcError(f"{message.name}: SecOC needs the signal {name}")


def _fv_bits(message: Message) -> int:
    return next(s.length for s in message.signals if s.name == FRESHNESS_SIGNAL)


def secured_pdus(database: Database) -> dict[str, SecuredPdu]:
    """Every authenticated message of the DBC, by name."""
    by_id = {m.frame_id: m for m in database.messages}
    out: dict[str, SecuredPdu] = {}
    for message in database.messages:
        spec = MessageSpec.of(message)
        names = {s.name for s in message.signals}
        if is_join(names):
            continue  # its MAC is the join's (`hil.protocol.join`)
        if spec.authentic_id is not None:
            authentic = by_id.get(spec.authentic_id)
            if authentic is None:
                raise DbcError(
                    f"{message.name}: SecOCAuthenticId 0x{spec.authentic_id:03X} unknown"
                )
            auth_spec = MessageSpec.of(authentic)
            if auth_spec.e2e_data_id is None or auth_spec.senders != spec.senders:
                raise DbcError(
                    f"{message.name}: its authentic {authentic.name} needs E2E and the same sender"
                )
            epoch = _signal(message, EPOCH_SIGNAL, 32) if EPOCH_SIGNAL in names else None
            if (epoch is not None) != (authentic.name == TICK):
                raise DbcError(f"{message.name}: an Epoch belongs to the tick's crypto PDU only")
            out[authentic.name] = SecuredPdu(
                name=authentic.name,
                frame_id=authentic.frame_id,
                data_id=auth_spec.e2e_data_id,
                sender=auth_spec.senders[0],
                length=authentic.length,
                crypto_name=message.name,
                crypto_id=message.frame_id,
                crypto_length=message.length,
                fv_shift=_signal(message, FRESHNESS_SIGNAL),
                fv_bits=_fv_bits(message),
                mac_shift=_signal(message, MAC_SIGNAL, MAC_BITS),
                epoch_shift=epoch,
                link_crc_shift=_signal(message, LINK_CRC, 8) if LINK_CRC in names else None,
                link_counter_shift=_signal(message, LINK_COUNTER, 4),
            )
        elif MAC_SIGNAL in names or FRESHNESS_SIGNAL in names:
            if spec.e2e_data_id is None:
                raise DbcError(f"{message.name}: in-frame SecOC needs E2E protection (E2EDataId)")
            out[message.name] = SecuredPdu(
                name=message.name,
                frame_id=message.frame_id,
                data_id=spec.e2e_data_id,
                sender=spec.senders[0],
                length=message.length,
                crypto_name=None,
                crypto_id=None,
                crypto_length=0,
                fv_shift=_signal(message, FRESHNESS_SIGNAL, 8),
                fv_bits=8,
                mac_shift=_signal(message, MAC_SIGNAL, MAC_BITS),
                epoch_shift=None,
                link_crc_shift=None,
            )
    return out
