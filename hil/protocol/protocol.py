"""`Protocol`: the DBC loaded once (cantools), its messages bound to the typed classes of
`hil.protocol.messages` and compiled into one `MessageCodec` each. Stateless: strict encode and checked
decode of one frame by message name, id or typed message."""

from __future__ import annotations

import copy
import os
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from cantools.database.can import Database

from hil.protocol.binding import bind_all
from hil.protocol.codec import MessageCodec
from hil.protocol.dbc import MessageSpec, default_dbc_path, load_database
from hil.protocol.errors import DbcError, EncodeError, FrameError, RejectReason
from hil.protocol.messages import CanMessage, as_signals
from hil.protocol.secoc_layout import SecuredPdu, secured_pdus
from hil.protocol.timebase import STEP_S, TICK


class Decoded(NamedTuple):
    """A frame that passed every check: its typed message; the alive counter (None for an
    unprotected message) apart from the values, the CRC gone. (A named tuple: built for every
    received frame, it costs a third of a frozen dataclass.)"""

    name: str
    frame_id: int
    message: CanMessage
    counter: int | None = None
    timestamp: float = 0.0

    @property
    def signals(self) -> dict[str, int | float]:
        """DBC signal name -> physical value (bools and enumerations as int), as cantools decodes."""
        return as_signals(self.message)


class Protocol:
    """The DBC protocol. Load once, then encode/decode frames by name, id or typed message.

    Loading fails with `DbcError` for an unreadable DBC and with `MessageTypeError` (a
    `DbcError`) when a typed message class does not fit its DBC message. `lenient`: a DBC of
    another protocol version (a run folder's copy, `hil.runfolder.dbc`) to read its logs back: the
    messages that do not fit a typed class decode to plain ones (`binding.generic_class`).
    """

    def __init__(
        self, dbc_path: str | os.PathLike[str] | None = None, *, lenient: bool = False
    ) -> None:
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        self.database: Database = load_database(path)
        self.dbc_path = path
        self.specs: dict[str, MessageSpec] = {
            m.name: MessageSpec.of(m) for m in self.database.messages
        }
        self.codecs: dict[str, MessageCodec] = {
            name: MessageCodec(self.specs[name], cls, layouts)
            for name, (cls, layouts) in bind_all(self.database, lenient=lenient).items()
        }
        self._by_id = {c.spec.frame_id: c for c in self.codecs.values()}
        self._by_type = {c.message_type: c for c in self.codecs.values()}
        #: The authenticated messages (SecOC), by authentic message name.
        self.secured: dict[str, SecuredPdu] = secured_pdus(self.database)
        #: The cryptographic PDUs (secured I-PDU collections), by their frame id.
        self.crypto_by_id: dict[int, SecuredPdu] = {
            p.crypto_id: p for p in self.secured.values() if p.crypto_id is not None
        }
        self.crypto_names = frozenset(
            p.crypto_name for p in self.crypto_by_id.values() if p.crypto_name is not None
        )
        #: Each cryptographic PDU's name -> the message it authenticates.
        self.authentic_of: dict[str, str] = {
            p.crypto_name: p.name for p in self.secured.values() if p.crypto_name
        }
        self.frame_memo: dict[int, tuple[Any, Any]] | None = None
        """In-process runs (`hil sim`), whose bus hands every receiver the same frame object:
        a dict here lets the `Receiver`s of this protocol decode each frame once (`id(frame)`
        -> (frame, decode result), the frame kept alive while its entry lives). None: none."""

    @classmethod
    def shared(
        cls, dbc_path: str | os.PathLike[str] | None = None, *, lenient: bool = False
    ) -> Protocol:
        """As ``Protocol(dbc_path, lenient=lenient)``, but the DBC parsed and its codecs compiled
        once per process for each DBC content and leniency (a campaign worker runs many cells,
        each with the DBC copy of its own folder): a copy of the first one built. The database,
        specs, typed classes and compiled codecs are read-only once built and are shared; the
        copy has dicts, `dbc_path` and `frame_memo` (None) of its own, so that nothing a run sets
        on its protocol reaches another's. A lenient load of a DBC that loaded strictly is that
        one (its every message fitted its typed class)."""
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        try:
            key = (path.read_bytes(), lenient)
        except OSError:
            return cls(path, lenient=lenient)  # the error of an unreadable DBC
        with _SHARED_LOCK:
            first = _SHARED.get(key)
            if first is None and lenient:  # a DBC that loaded strictly: every message fitted
                first = _SHARED.get((key[0], False))
            if first is None:
                first = _SHARED[key] = cls(path, lenient=lenient)
        twin = copy.copy(first)
        twin.__dict__.update({k: dict(v) for k, v in vars(first).items() if isinstance(v, dict)})
        twin.dbc_path, twin.frame_memo = path, None
        return twin

    def with_crypto(self, name: str) -> tuple[str, ...]:
        """Message `name` and, for a secured I-PDU collection, its cryptographic PDU: what a
        fault of the message keeps off the wire or spoils."""
        pdu = self.secured.get(name)
        return (name, pdu.crypto_name) if pdu is not None and pdu.crypto_name else (name,)

    @property
    def version(self) -> str:
        """The protocol version this rig speaks: the DBC's ``VERSION`` (docs/protocol-changelog.md)."""
        return self.database.version or "unversioned"

    # -- lookup -------------------------------------------------------------------------------
    def spec(self, name: str) -> MessageSpec:
        return self.codec(name).spec

    def spec_by_id(self, frame_id: int) -> MessageSpec | None:
        codec = self._by_id.get(frame_id)
        return codec.spec if codec is not None else None

    def codec(self, name: str) -> MessageCodec:
        try:
            return self.codecs[name]
        except KeyError:
            raise EncodeError(f"unknown message {name!r}") from None

    def codec_by_id(self, frame_id: int) -> MessageCodec | None:
        return self._by_id.get(frame_id)

    def codec_of(self, message: CanMessage) -> MessageCodec:
        try:
            return self._by_type[type(message)]
        except KeyError:
            raise EncodeError(f"{message!r} is not a typed message of this protocol") from None

    def message_type(self, name: str) -> type[CanMessage]:
        return self.codec(name).message_type

    def received_by(self, node: str) -> list[str]:
        """Names of the messages that the DBC lists `node` as a receiver of."""
        return [s.name for s in self.specs.values() if node in s.receivers]

    def sent_by(self, node: str) -> list[str]:
        return [s.name for s in self.specs.values() if node in s.senders]

    # -- typed <-> signals --------------------------------------------------------------------
    def from_signals(self, name: str, signals: Mapping[str, Any]) -> CanMessage:
        """The typed message of DBC signal name -> value (every signal, no CRC or counter)."""
        codec = self.codec(name)
        values = codec.values_of(signals)
        args = []
        for v, layout in zip(values, codec.layouts, strict=True):
            table = layout.table
            exact = isinstance(v, int) or (isinstance(v, float) and v.is_integer())
            if table is not None and exact and 0 <= v < len(table) and table[int(v)] is not None:
                v = table[int(v)]
            args.append(v)
        return codec.message_type(*args)

    # -- encode -------------------------------------------------------------------------------
    def encode(self, name: str, signals: Mapping[str, Any], counter: int = 0) -> bytes:
        """Encode `signals` of message `name` strictly; E2E messages get `counter` and the CRC.

        Every signal except CRC and AliveCounter must be given, finite and within the DBC range.
        """
        codec = self.codec(name)
        return bytes(codec.encode(codec.values_of(signals), counter))

    def encode_message(
        self, message: CanMessage, counter: int = 0, *, saturate: bool = False
    ) -> bytes:
        """Encode a typed message (strictly, or limited to the DBC ranges with `saturate`)."""
        return bytes(self.codec_of(message).encode_message(message, counter, saturate))

    def saturate(self, name: str, signals: Mapping[str, float]) -> dict[str, float]:
        """`signals` limited to the DBC range of each signal, as a sensor or a truth logger saturates."""
        layouts = {s.signal: s for s in self.codec(name).layouts}
        out = dict(signals)
        for key, value in out.items():
            s = layouts.get(key)
            if s is not None:
                out[key] = min(max(value, s.minimum), s.maximum)
        return out

    # -- decode -------------------------------------------------------------------------------
    def decode(self, frame_id: int, data: bytes | bytearray) -> Decoded:
        """Check length, CRC and ranges of one frame and decode it; raise `FrameError` if bad.

        The alive counter sequence is checked by `Receiver`, which has the state for it.
        """
        codec = self._by_id.get(frame_id)
        if codec is None:
            raise FrameError(RejectReason.UNKNOWN_ID, frame_id, "not in the DBC")
        message, counter = codec.decode(data)
        return Decoded(codec.spec.name, frame_id, message, counter)


_SHARED: dict[tuple[bytes, bool], Protocol] = {}
"""`Protocol.shared`'s first protocol of each DBC content and leniency (never handed out)."""
_SHARED_LOCK = threading.Lock()


def require_rig_tick(protocol: Protocol) -> Protocol:
    """`protocol` if its DBC's tick cycles at the rig's step, else a `DbcError`: a node derives
    its receive timeouts from the cycle times, and the rig steps every STEP_S whatever the DBC
    says. Checked where the rig runs on a DBC (`hil.node.runtime.Node`, the CAN-free loop); a
    log is decoded with any DBC."""
    tick = protocol.specs.get(TICK)
    cycle = tick.cycle_time_s if tick is not None else None
    if cycle is not None and abs(cycle - STEP_S) > 1e-9:
        raise DbcError(
            f"{protocol.dbc_path}: {TICK} has GenMsgCycleTime {cycle * 1000:g} ms, but the rig "
            f"steps every {STEP_S * 1000:g} ms (firmware_sim.timebase.STEP_S)"
        )
    return protocol
