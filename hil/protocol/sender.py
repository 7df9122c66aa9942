"""`Sender`: the stateful sending end of the protocol, the alive counters of one transmitting
node and, with a SecOC session, the authentication of its frames (`hil.protocol.secoc`)."""

from __future__ import annotations

import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import can

from hil.protocol.codec import MessageCodec
from hil.protocol.e2e import COUNTER_MODULO
from hil.protocol.errors import EncodeError
from hil.protocol.messages import CanMessage
from hil.protocol.protocol import Protocol
from hil.protocol.secoc import Authenticator, Session
from hil.protocol.secoc_layout import SecuredPdu


class SenderHook(typing.Protocol):
    """Sender-side fault injection in a `Sender`'s stack (`hil.faults.sender.SenderFaults`)."""

    def before_encode(
        self, codec: MessageCodec, values: Sequence[Any], counter: int
    ) -> tuple[Sequence[Any], int]:
        """The field values and the alive counter a frame is encoded with."""
        ...

    def after_e2e(self, codec: MessageCodec, data: bytearray) -> bytearray:
        """The frame's bytes after the E2E protection (and an in-frame MAC)."""
        ...


class _Route(NamedTuple):
    """How the frames of one message are made: looked up once per message class or name."""

    codec: MessageCodec
    name: str
    frame_id: int
    encode_typed: tuple[Callable[..., bytearray], Callable[..., bytearray]]
    counted: bool  # E2E-protected: its alive counter advances with every frame
    pdu: SecuredPdu | None  # authenticated (None without a session)


class Sender:
    """One transmitting node: encodes frames with its own alive counters and, with a SecOC
    `session`, authenticates them (`hil.protocol.secoc`)."""

    def __init__(self, protocol: Protocol, session: Session | None = None) -> None:
        self.protocol = protocol
        self._counters: dict[str, int] = {}
        self._auth = Authenticator(session) if session is not None else None
        self._secured = protocol.secured if session is not None else {}
        self._routes: dict[type | str, _Route] = {}  # by typed message class, or by name
        self.fault_hook: SenderHook | None = None
        """Sender-side fault injection (`hil.faults.sender.SenderFaults`), None without faults:
        ``before_encode(codec, values, counter) -> (values, counter)`` sees the values and the
        alive counter, ``after_e2e(codec, data) -> data`` the protected bytes (after the MAC: a
        faulted frame is still authentic, and the receivers' E2E checks decide)."""

    def _route(self, message: CanMessage | str) -> _Route:
        """The route of a typed message's class or of a message name, made on first use."""
        key = message if isinstance(message, str) else type(message)
        route = self._routes.get(key)
        if route is None:
            codec = (
                self.protocol.codec(message)
                if isinstance(message, str)
                else self.protocol.codec_of(message)
            )
            spec = codec.spec
            route = self._routes[key] = _Route(
                codec,
                spec.name,
                spec.frame_id,
                codec.encode_typed,
                spec.e2e_data_id is not None,
                self._secured.get(spec.name),
            )
        return route

    def message(
        self,
        message: CanMessage | str,
        signals: Mapping[str, Any] | None = None,
        *,
        saturate: bool = False,
    ) -> can.Message:
        """The (authentic) frame of a typed message, or of message `name` with DBC `signals`.

        `saturate` limits every value to its DBC range (sensors and logs; commands must not).
        """
        frames = self.frames(message, signals, saturate=saturate)
        if not frames:
            raise EncodeError(f"{message!r}: no SecOC epoch yet (no authentic HIL_Tick)")
        return frames[0]

    def frames(
        self,
        message: CanMessage | str,
        signals: Mapping[str, Any] | None = None,
        *,
        saturate: bool = False,
    ) -> tuple[can.Message, ...]:
        """The frames of one message: its frame and, for a secured I-PDU collection, its
        cryptographic PDU after it; none for an authenticated message while the session has no
        epoch (a follower before the first authentic tick)."""
        hook = self.fault_hook
        route: _Route | None
        values: Sequence[Any] | None
        if message.__class__ is str:
            route = self._route(message)
            values = route.codec.values_of(signals or {})
        else:
            route = self._routes.get(message.__class__)
            if route is None:
                if isinstance(message, str):  # a str subclass (StrEnum, numpy.str_): a name
                    return self.frames(str(message), signals, saturate=saturate)
                route = self._route(message)
            values = None if hook is None else route.codec.field_values(message)
        counter = next_counter = self._counters.get(route.name, 0)
        # 1. signals and alive counter, E2E CRC (free bytes zero)
        if values is None:  # a typed message: encoded from its fields
            data = route.encode_typed[saturate](message, counter)
        else:
            if hook is not None:  # sender faults act inside the stack, before the MAC
                values, counter = hook.before_encode(route.codec, values, counter)
            data = route.codec.encode(values, counter, saturate)
        frames: tuple[can.Message, ...]
        if route.pdu is None and hook is None:  # the common case: no SecOC, no fault
            frames = (can.Message(arbitration_id=route.frame_id, data=data, is_extended_id=False),)
        else:  # EncodeError (a fifth tick in a step): the alive counter does not move
            frames = self._protected(route, data)
        if route.counted:
            self._counters[route.name] = (next_counter + 1) % COUNTER_MODULO
        return frames

    def _protected(self, route: _Route, data: bytearray) -> tuple[can.Message, ...]:
        """The frames of an authenticated or faulted message whose E2E frame is `data`."""
        pdu, auth, hook = route.pdu, self._auth, self.fault_hook
        step = None
        if pdu is not None:
            assert auth is not None
            if not auth.session.ready:
                return ()  # cannot sign yet (no epoch, or a joined follower before its first tick)
            if pdu.in_frame:
                # 2. SecOC: the MAC inserted here (freshness and MAC into the free bytes), then
                # the E2E CRC again, last, over the whole frame
                auth.secure_in_frame(pdu, data)
            elif pdu.epoch_shift is not None:  # the tick: its step as a receiver decodes it
                step = route.codec.decode(data)[0].step_index  # (5.0 or 5.4 encode as 5)
        if hook is not None:  # a spoiled CRC of an authentic frame
            data = hook.after_e2e(route.codec, data)
        frame = can.Message(arbitration_id=route.frame_id, data=data, is_extended_id=False)
        if pdu is None or pdu.in_frame:
            return (frame,)
        # 2'. SecOC, secured I-PDU collection: the cryptographic PDU of the final frame
        assert auth is not None and pdu.crypto_id is not None
        crypto = auth.crypto_pdu(pdu, data, step)
        return frame, can.Message(arbitration_id=pdu.crypto_id, data=crypto, is_extended_id=False)
