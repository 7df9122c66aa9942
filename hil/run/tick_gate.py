"""The recorder's check of the plant's ticks: a tick steps the log only when it is authentic.

With SecOC on, the recorder holds the plant's key and the run's epoch (`hil.run.recorder`). A
``HIL_Tick`` is held until its crypto PDU (``HIL_TickAuth``) comes and is a tick of the run
(places frames on its step, ends the run) only if the crypto PDU's link names it, its MAC is
the plant's and its freshness is new, as at a node (`hil.protocol.secoc.Verifier`). Every
other frame of the two ids (a forged tick, a crypto PDU of none, an old run's) is passed on as
a plain frame: logged, judged after the run in ``bus.auth``, and never a step. Without SecOC a
tick counts as it comes (E2E only, as at the nodes).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import cast

import can

from hil.protocol import FrameError, Protocol
from hil.protocol.messages import HilTick
from hil.protocol.receiver import PENDING_LIMIT
from hil.protocol.roles import Role
from hil.protocol.secoc import AuthConfig, Verifier
from hil.protocol.timebase import TICK

HELD_TICKS = PENDING_LIMIT
"""Ticks waiting for their crypto PDU, as many as a node holds (a burst of forged ticks between
the real tick and its crypto PDU does not push it out); older ones pass as plain frames."""


@dataclass(frozen=True)
class Gated:
    """A frame to place: `tick` if it is an authentic tick (its crypto PDU comes right after)."""

    msg: can.Message
    tick: bool


class TickGate:
    """`feed(msg)`: the frames to place, in order, each marked whether it is an authentic tick."""

    def __init__(self, protocol: Protocol, auth: AuthConfig | None) -> None:
        self._protocol = protocol
        self._pdu = protocol.secured[TICK]
        self.tick_id = self._pdu.frame_id
        self.auth_id = self._pdu.crypto_id if auth is not None else None
        self._verifier: Verifier | None = None
        if auth is not None:
            plant = Role.PLANT.node
            self._verifier = Verifier(AuthConfig({plant: auth.keys[plant]}, auth.epoch).session())
        self._held: deque[can.Message] = deque()
        self.forged = 0
        """Frames of the tick's ids that were no authentic tick of this run."""

    def feed(self, msg: can.Message) -> list[Gated]:
        fid = msg.arbitration_id
        if self._verifier is None or fid not in (self.tick_id, self.auth_id):
            return [Gated(msg, fid == self.tick_id and self._verifier is None)]
        if fid == self.tick_id:
            self._held.append(msg)
            if len(self._held) > HELD_TICKS:
                self.forged += 1
                return [Gated(self._held.popleft(), False)]
            return []
        for i, tick in enumerate(self._held):
            if self._authentic(tick, msg):
                del self._held[i]
                return [Gated(tick, True), Gated(msg, False)]
        self.forged += 1
        return [Gated(msg, False)]

    def _authentic(self, tick: can.Message, crypto: can.Message) -> bool:
        """The crypto PDU names `tick` and carries the plant's MAC over it (committed if so)."""
        verifier, pdu = self._verifier, self._pdu
        assert verifier is not None
        authentic, data = bytes(tick.data), bytes(crypto.data)
        if len(data) != pdu.crypto_length or not verifier.links(pdu, data, authentic):
            return False
        try:
            tick_message = cast(HilTick, self._protocol.decode(self.tick_id, authentic).message)
            step = tick_message.step_index
            counter, epoch = verifier.verify_crypto(pdu, data, authentic, step)
        except FrameError:
            return False
        verifier.commit(pdu, counter, epoch)
        verifier.session.step = step
        return True

    def flush(self) -> list[can.Message]:
        """Ticks that never got their crypto PDU (the end of a cut run): plain frames."""
        held = list(self._held)
        self._held.clear()
        self.forged += len(held)
        return held
