"""The protocol as AUTOSAR 4 ARXML (`export_arxml`), and back (`load_arxml`).

What the DBC says, in the structures of AUTOSAR's System Template, so that an AUTOSAR toolchain
(and cantools' ARXML reader) takes the protocol, E2E and SecOC included:

- one ``CAN-CLUSTER`` (500 kbit/s) with a ``CAN-FRAME-TRIGGERING`` per message (its id), a
  ``CAN-FRAME`` (its DLC) and the ``I-SIGNAL-I-PDU`` it carries: each signal an ``I-SIGNAL``
  (length, ``SW-BASE-TYPE`` unsigned or two's complement), its ``SYSTEM-SIGNAL`` with a
  ``COMPU-METHOD`` (``LINEAR``, the DBC's scale and offset over its raw range, or
  ``SCALE_LINEAR_AND_TEXTTABLE`` with the value table) and its unit, mapped at its DBC start
  bit, little-endian (``MOST-SIGNIFICANT-BYTE-LAST``); the cycle time as the PDU's
  ``CYCLIC-TIMING``; the senders and receivers as each node's ``I-SIGNAL-I-PDU-GROUP`` s;
- E2E: an ``END-TO-END-PROTECTION-SET`` with one ``END-TO-END-PROTECTION`` per protected
  message: ``PROFILE_01`` (CRC-8 SAE J1850 in byte 0, the 4-bit alive counter at bit 8, the
  16-bit data id ``E2EDataId`` in mode ``ALL-16-BIT``);
- SecOC: a ``SECURED-I-PDU`` for each frame that carries a freshness value and a MAC in the
  layout AUTOSAR gives a secured I-PDU (its payload first, then the truncated freshness value,
  then the truncated authenticator, MSB first): the in-frame messages (payload: their signals,
  4 bytes) and the crypto PDUs of the secured I-PDU collections (``USE-AS-CRYPTOGRAPHIC-I-PDU``;
  payload: the message link, ``LinkCrc`` and ``LinkCounter``, the authentic message named by
  the ``DATA-ID``, its data id = ``SecOCAuthenticId``). Authentication ``AES_CMAC_128`` (24 of
  128 bits sent), freshness 64 bits (8 sent; ``HIL_TickAuth``, whose 4 freshness bits come
  before the epoch, is a secured I-PDU whose payload holds them, none sent after it).

AUTOSAR's signals live in one namespace, so the exporter names each ``I-SIGNAL`` and
``SYSTEM-SIGNAL`` ``<Message>_<Signal>``; cantools names the secured PDU's freshness and
authenticator ``<Message>_Freshness`` and ``<Message>_Authenticator``. `load_arxml` maps every
name back to the DBC's (``Authenticator`` is ``Mac``), so the two databases decode every frame
alike.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

from hil.protocol.dbc import MessageSpec
from hil.protocol.e2e import COUNTER_SHIFT
from hil.protocol.secoc_layout import (
    FRESHNESS_SIGNAL,
    LINK_COUNTER,
    LINK_CRC,
    MAC_BITS,
    MAC_SIGNAL,
)

__all__ = ["AUTH_PROPS", "FRESHNESS_PROPS", "export_arxml", "load_arxml"]

NS = "http://autosar.org/schema/r4.0"
AUTH_PROPS = "AES_CMAC_128"
FRESHNESS_PROPS = "FRESHNESS_64"
FRESHNESS_IN_PAYLOAD = "FRESHNESS_64_IN_PAYLOAD"
"""The tick's crypto PDU: its 4 freshness bits are a payload signal, none sent after it."""
FRESHNESS_BITS = 64
AUTHENTICATOR = "Authenticator"
"""cantools' name of a secured I-PDU's truncated authenticator (the DBC's ``Mac``)."""
NODES = ("PLANT", "ECU", "TCU", "LOGGER")


def _el(parent: ET.Element, tag: str, text: object = None, **attrs: str) -> ET.Element:
    child = ET.SubElement(parent, tag, attrs)
    if text is not None:
        child.text = str(text)
    return child


def _ref(parent: ET.Element, tag: str, dest: str, path: str) -> ET.Element:
    return _el(parent, tag, path, DEST=dest)


def _package(parent: ET.Element, name: str) -> ET.Element:
    pkg = _el(parent, "AR-PACKAGE")
    _el(pkg, "SHORT-NAME", name)
    return _el(pkg, "ELEMENTS")


def _named(parent: ET.Element, tag: str, name: str) -> ET.Element:
    element = _el(parent, tag)
    _el(element, "SHORT-NAME", name)
    return element


def _conditional(parent: ET.Element, tag: str) -> ET.Element:
    variants = _el(parent, tag)
    return _el(_el(variants, "SW-DATA-DEF-PROPS-VARIANTS"), "SW-DATA-DEF-PROPS-CONDITIONAL")


def _secured_layout(message: Message) -> tuple[int, int] | None:
    """(payload length [bytes], freshness bits sent after it) when `message` ends in AUTOSAR's
    secured I-PDU layout: its payload, the truncated freshness value (8 bits, or none when the
    freshness is a payload signal: the tick's 4 bits), the 24-bit authenticator MSB first to
    the frame's end; else None."""
    signals = {s.name: s for s in message.signals}
    mac = signals.get(MAC_SIGNAL)
    if mac is None or mac.length != MAC_BITS or mac.byte_order != "big_endian":
        return None
    mac_first_byte = message.length - MAC_BITS // 8
    if mac.start != mac_first_byte * 8 + 7:
        return None
    fv = signals.get(FRESHNESS_SIGNAL)
    sent = fv is not None and fv.length == 8 and fv.start == (mac_first_byte - 1) * 8
    payload = mac_first_byte - 1 if sent else mac_first_byte
    rest = [
        x for n, x in signals.items() if n != MAC_SIGNAL and not (sent and n == FRESHNESS_SIGNAL)
    ]
    if any(x.start + x.length > payload * 8 for x in rest):
        return None
    return payload, 8 if sent else 0


class _Writer:
    """Builds the ARXML tree of one DBC (see the module docstring)."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self.root = ET.Element("AUTOSAR", {"xmlns": NS})
        packages = _el(self.root, "AR-PACKAGES")
        self.cluster = _package(packages, "Cluster")
        self.frames = _package(packages, "CanFrame")
        self.pdus = _package(packages, "ISignalIPdu")
        self.secured = _package(packages, "SecuredIPdu")
        self.signals = _package(packages, "ISignal")
        self.system_signals = _package(packages, "SystemSignal")
        self.compu = _package(packages, "CompuMethod")
        self.units = _package(packages, "Unit")
        self.base_types = _package(packages, "SwBaseType")
        self.groups = _package(packages, "PduGroups")
        self.ecus = _package(packages, "Ecu")
        self.e2e = _package(packages, "E2E")
        self.secoc = _package(packages, "SecOC")
        self._units: set[str] = set()
        self._base_types: set[str] = set()
        self._tx: dict[str, list[str]] = {n: [] for n in NODES}
        self._rx: dict[str, list[str]] = {n: [] for n in NODES}

    def write(self) -> ET.Element:
        channel = self._channel()
        triggerings = _el(channel, "FRAME-TRIGGERINGS")
        pdu_triggerings = _el(channel, "PDU-TRIGGERINGS")
        protections = _el(
            _named(self.e2e, "END-TO-END-PROTECTION-SET", "E2E"), "END-TO-END-PROTECTIONS"
        )
        self._secoc_props()
        for message in sorted(self.db.messages, key=lambda m: m.frame_id):
            self._message(message, triggerings, pdu_triggerings, protections)
        self._node_groups()
        return self.root

    def _channel(self) -> ET.Element:
        cluster = _named(self.cluster, "CAN-CLUSTER", "clutch_hil")
        conditional = _el(_el(cluster, "CAN-CLUSTER-VARIANTS"), "CAN-CLUSTER-CONDITIONAL")
        _el(conditional, "BAUDRATE", 500_000)
        channels = _el(conditional, "PHYSICAL-CHANNELS")
        channel = _named(channels, "CAN-PHYSICAL-CHANNEL", "CAN")
        _el(conditional, "PROTOCOL-VERSION", "can2.0a")
        return channel

    def _secoc_props(self) -> None:
        props = _named(self.secoc, "SECURE-COMMUNICATION-PROPS-SET", "SecOC")
        auth = _named(
            _el(props, "AUTHENTICATION-PROPSS"),
            "SECURE-COMMUNICATION-AUTHENTICATION-PROPS",
            AUTH_PROPS,
        )
        _el(auth, "AUTH-ALGORITHM", "CMAC/AES-128")
        _el(auth, "AUTH-INFO-TX-LENGTH", MAC_BITS)
        freshness = _el(props, "FRESHNESS-PROPSS")
        for name, sent in ((FRESHNESS_PROPS, 8), (FRESHNESS_IN_PAYLOAD, 0)):
            fresh = _named(freshness, "SECURE-COMMUNICATION-FRESHNESS-PROPS", name)
            _el(fresh, "FRESHNESS-VALUE-LENGTH", FRESHNESS_BITS)
            _el(fresh, "FRESHNESS-VALUE-TX-LENGTH", sent)

    def _message(
        self,
        message: Message,
        triggerings: ET.Element,
        pdu_triggerings: ET.Element,
        protections: ET.Element,
    ) -> None:
        name = message.name
        trig = _named(triggerings, "CAN-FRAME-TRIGGERING", name)
        _ref(trig, "FRAME-REF", "CAN-FRAME", f"/CanFrame/{name}")
        _el(trig, "CAN-ADDRESSING-MODE", "EXTENDED" if message.is_extended_frame else "STANDARD")
        _el(trig, "CAN-FRAME-RX-BEHAVIOR", "CAN-20")
        _el(trig, "CAN-FRAME-TX-BEHAVIOR", "CAN-20")
        _el(trig, "IDENTIFIER", message.frame_id)
        frame = _named(self.frames, "CAN-FRAME", name)
        if message.comment:
            _el(_el(frame, "DESC"), "L-2", message.comment, L="FOR-ALL")
        _el(frame, "FRAME-LENGTH", message.length)
        layout = _secured_layout(message)
        payload_len = None if layout is None else layout[0]
        fv_sent = layout is not None and layout[1] > 0
        spec = MessageSpec.of(message)
        pdu_name = name if payload_len is None else f"{name}_Payload"
        carried = "I-SIGNAL-I-PDU" if payload_len is None else "SECURED-I-PDU"
        carried_path = f"/ISignalIPdu/{name}" if payload_len is None else f"/SecuredIPdu/{name}"
        mapping = _named(_el(frame, "PDU-TO-FRAME-MAPPINGS"), "PDU-TO-FRAME-MAPPING", name)
        _el(mapping, "PACKING-BYTE-ORDER", "MOST-SIGNIFICANT-BYTE-LAST")
        _ref(mapping, "PDU-REF", carried, carried_path)
        _el(mapping, "START-POSITION", 0)
        secoc = {MAC_SIGNAL, FRESHNESS_SIGNAL} if fv_sent else {MAC_SIGNAL}
        signals = [s for s in message.signals if payload_len is None or s.name not in secoc]
        self._pdu(
            message, pdu_name, payload_len if payload_len is not None else message.length, signals
        )
        triggering = _named(pdu_triggerings, "PDU-TRIGGERING", f"{pdu_name}_Triggering")
        _ref(triggering, "I-PDU-REF", "I-SIGNAL-I-PDU", f"/ISignalIPdu/{pdu_name}")
        if payload_len is not None:
            self._secured(message, spec, f"{pdu_name}_Triggering", fv_sent)
            triggering = _named(pdu_triggerings, "PDU-TRIGGERING", f"{name}_Triggering")
            _ref(triggering, "I-PDU-REF", "SECURED-I-PDU", carried_path)
        if spec.e2e_data_id is not None:
            self._protection(protections, message, spec.e2e_data_id, pdu_name)
        for node in message.senders:
            self._tx.setdefault(node, []).append(pdu_name)
        for node in {r for s in message.signals for r in s.receivers}:
            self._rx.setdefault(node, []).append(pdu_name)

    def _pdu(self, message: Message, pdu_name: str, length: int, signals: Iterable[Signal]) -> None:
        pdu = _named(self.pdus, "I-SIGNAL-I-PDU", pdu_name)
        _el(pdu, "LENGTH", length)
        if message.cycle_time:
            timing = _el(
                _el(_el(pdu, "I-PDU-TIMING-SPECIFICATIONS"), "I-PDU-TIMING"),
                "TRANSMISSION-MODE-DECLARATION",
            )
            cyclic = _el(_el(timing, "TRANSMISSION-MODE-TRUE-TIMING"), "CYCLIC-TIMING")
            _el(_el(cyclic, "TIME-OFFSET"), "VALUE", 0)
            _el(_el(cyclic, "TIME-PERIOD"), "VALUE", repr(message.cycle_time / 1000.0))
        mappings = _el(pdu, "I-SIGNAL-TO-PDU-MAPPINGS")
        for sig in signals:
            unique = f"{message.name}_{sig.name}"
            mapping = _named(mappings, "I-SIGNAL-TO-I-PDU-MAPPING", unique)
            _ref(mapping, "I-SIGNAL-REF", "I-SIGNAL", f"/ISignal/{unique}")
            order = (
                "MOST-SIGNIFICANT-BYTE-FIRST"
                if sig.byte_order == "big_endian"
                else "MOST-SIGNIFICANT-BYTE-LAST"
            )
            _el(mapping, "PACKING-BYTE-ORDER", order)
            _el(mapping, "START-POSITION", sig.start)
            self._signal(unique, sig)
        _el(pdu, "UNUSED-BIT-PATTERN", 0)

    def _signal(self, unique: str, sig: Signal) -> None:
        isig = _named(self.signals, "I-SIGNAL", unique)
        _el(isig, "LENGTH", sig.length)
        base = self._base_type(sig)
        props = _conditional(isig, "NETWORK-REPRESENTATION-PROPS")
        _ref(props, "BASE-TYPE-REF", "SW-BASE-TYPE", f"/SwBaseType/{base}")
        _ref(isig, "SYSTEM-SIGNAL-REF", "SYSTEM-SIGNAL", f"/SystemSignal/{unique}")
        system = _named(self.system_signals, "SYSTEM-SIGNAL", unique)
        if sig.comment:
            _el(_el(system, "DESC"), "L-2", sig.comment, L="FOR-ALL")
        phys = _conditional(system, "PHYSICAL-PROPS")
        _ref(phys, "COMPU-METHOD-REF", "COMPU-METHOD", f"/CompuMethod/{unique}")
        if sig.unit:
            _ref(phys, "UNIT-REF", "UNIT", f"/Unit/{self._unit(sig.unit)}")
        self._compu(unique, sig)

    def _compu(self, unique: str, sig: Signal) -> None:
        method = _named(self.compu, "COMPU-METHOD", unique)
        _el(method, "CATEGORY", "SCALE_LINEAR_AND_TEXTTABLE" if sig.choices else "LINEAR")
        scales = _el(_el(method, "COMPU-INTERNAL-TO-PHYS"), "COMPU-SCALES")
        for raw, text in sorted((sig.choices or {}).items()):
            entry = _el(scales, "COMPU-SCALE")
            _el(entry, "LOWER-LIMIT", int(raw))
            _el(entry, "UPPER-LIMIT", int(raw))
            _el(_el(entry, "COMPU-CONST"), "VT", str(text))
        scale = _el(scales, "COMPU-SCALE")
        lo, hi = _raw_range(sig)
        _el(scale, "LOWER-LIMIT", lo)
        _el(scale, "UPPER-LIMIT", hi)
        coeffs = _el(scale, "COMPU-RATIONAL-COEFFS")
        numerator = _el(coeffs, "COMPU-NUMERATOR")
        _el(numerator, "V", repr(float(sig.offset)))
        _el(numerator, "V", repr(float(sig.scale)))
        _el(_el(coeffs, "COMPU-DENOMINATOR"), "V", 1)

    def _unit(self, unit: str) -> str:
        name = "".join(c if c.isalnum() else "_" for c in unit)
        if name not in self._units:
            self._units.add(name)
            element = _named(self.units, "UNIT", name)
            _el(element, "DISPLAY-NAME", unit)
        return name

    def _base_type(self, sig: Signal) -> str:
        size = max(8, 1 << math.ceil(math.log2(sig.length)))
        name = f"{'S' if sig.is_signed else 'U'}{size}"
        if name not in self._base_types:
            self._base_types.add(name)
            base = _named(self.base_types, "SW-BASE-TYPE", name)
            _el(base, "CATEGORY", "FIXED_LENGTH")
            _el(base, "BASE-TYPE-SIZE", size)
            _el(base, "BASE-TYPE-ENCODING", "2C" if sig.is_signed else "NONE")
        return name

    def _secured(self, message: Message, spec: MessageSpec, payload: str, fv_sent: bool) -> None:
        pdu = _named(self.secured, "SECURED-I-PDU", message.name)
        _el(pdu, "LENGTH", message.length)
        _ref(
            pdu,
            "AUTHENTICATION-PROPS-REF",
            "SECURE-COMMUNICATION-AUTHENTICATION-PROPS",
            f"/SecOC/SecOC/{AUTH_PROPS}",
        )
        fresh = FRESHNESS_PROPS if fv_sent else FRESHNESS_IN_PAYLOAD
        _ref(
            pdu,
            "FRESHNESS-PROPS-REF",
            "SECURE-COMMUNICATION-FRESHNESS-PROPS",
            f"/SecOC/SecOC/{fresh}",
        )
        _ref(pdu, "PAYLOAD-REF", "PDU-TRIGGERING", f"/Cluster/clutch_hil/CAN/{payload}")
        props = _el(pdu, "SECURE-COMMUNICATION-PROPS")
        crypto = spec.authentic_id is not None
        data_id = spec.authentic_id if crypto else spec.e2e_data_id
        if data_id is not None:  # (a DBC without the attribute: none to say)
            _el(props, "DATA-ID", data_id)
        link = [s for s in message.signals if s.name in (LINK_CRC, LINK_COUNTER)]
        if crypto and link:  # the message link: the authentic frame's alive counter (and CRC)
            _el(props, "MESSAGE-LINK-LENGTH", sum(s.length for s in link))
            _el(props, "MESSAGE-LINK-POSITION", min(s.start for s in link))
            _el(pdu, "USE-AS-CRYPTOGRAPHIC-I-PDU", "true")

    def _protection(self, parent: ET.Element, message: Message, data_id: int, pdu: str) -> None:
        protection = _named(parent, "END-TO-END-PROTECTION", message.name)
        profile = _el(protection, "END-TO-END-PROFILE")
        _el(profile, "CATEGORY", "PROFILE_01")
        _el(profile, "COUNTER-OFFSET", COUNTER_SHIFT)
        _el(profile, "CRC-OFFSET", 0)
        _el(profile, "DATA-ID-MODE", "ALL-16-BIT")
        _el(_el(profile, "DATA-IDS"), "DATA-ID", data_id)
        _el(profile, "DATA-LENGTH", message.length * 8)
        _el(profile, "MAX-DELTA-COUNTER-INIT", 3)
        target = _el(
            _el(protection, "END-TO-END-PROTECTION-I-SIGNAL-I-PDUS"),
            "END-TO-END-PROTECTION-I-SIGNAL-I-PDU",
        )
        _ref(target, "I-SIGNAL-I-PDU-REF", "I-SIGNAL-I-PDU", f"/ISignalIPdu/{pdu}")

    def _node_groups(self) -> None:
        for node in sorted(set(self._tx) | set(self._rx)):
            if not self._tx.get(node) and not self._rx.get(node):
                continue
            ecu = _named(self.ecus, "ECU-INSTANCE", node)
            refs = _el(ecu, "ASSOCIATED-COM-I-PDU-GROUP-REFS")
            for direction, pdus in (
                ("OUT", self._tx.get(node, [])),
                ("IN", self._rx.get(node, [])),
            ):
                if not pdus:
                    continue
                group_name = f"{node}_{direction}"
                group = _named(self.groups, "I-SIGNAL-I-PDU-GROUP", group_name)
                _el(group, "COMMUNICATION-DIRECTION", direction)
                listed = _el(group, "I-SIGNAL-I-PDUS")
                for pdu in pdus:
                    _ref(
                        _el(listed, "I-SIGNAL-I-PDU-REF-CONDITIONAL"),
                        "I-SIGNAL-I-PDU-REF",
                        "I-SIGNAL-I-PDU",
                        f"/ISignalIPdu/{pdu}",
                    )
                _ref(
                    refs,
                    "ASSOCIATED-COM-I-PDU-GROUP-REF",
                    "I-SIGNAL-I-PDU-GROUP",
                    f"/PduGroups/{group_name}",
                )


def _raw_range(sig: Signal) -> tuple[int, int]:
    """The raw values of the DBC's [minimum, maximum] (the whole raw range without one)."""
    full = (
        (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1)
        if sig.is_signed
        else (0, (1 << sig.length) - 1)
    )
    if sig.minimum is None or sig.maximum is None:
        return full
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    return max(full[0], min(lo, hi)), min(full[1], max(lo, hi))


def export_arxml(db: Database, path: str | os.PathLike[str]) -> Path:
    """Write `db` (the protocol's DBC) as AUTOSAR 4 ARXML to `path`."""
    root = _Writer(db).write()
    ET.indent(root)
    path = Path(path)
    with open(path, "wb") as out:
        out.write(b'<?xml version="1.0" encoding="UTF-8"?>\n')
        out.write(ET.tostring(root, encoding="utf-8"))
        out.write(b"\n")
    return path


def load_arxml(path: str | os.PathLike[str]) -> Database:
    """An ARXML of `export_arxml` as a cantools database with the DBC's signal names."""
    db = cantools.database.load_file(str(path))
    if not isinstance(db, Database):
        raise TypeError(f"{path}: not a CAN database")
    for message in db.messages:
        prefix = f"{message.name}_"
        for sig in message.signals:
            if sig.name.startswith(prefix):
                short = sig.name[len(prefix) :]
                sig.name = MAC_SIGNAL if short == AUTHENTICATOR else short
        message.refresh()
    return db
