"""The Python fault hooks of `hil.run.sim.simulate` (tests): a hook per role sees every frame on its
way to that node and returns it, a new frame, or None (lost); `FaultRecord` keeps what they did
in the run's fault record (``faults.jsonl``, `hil.faults.record`); `sender_of` signs a frame a
hook rewrites as the node it fakes would (SecOC)."""

from __future__ import annotations

import typing
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import can

from firmware_sim.timebase import STEP_S
from hil.faults.record import EventSpool, frame_dict
from hil.node.bus import NodeBus
from hil.protocol import Protocol

if TYPE_CHECKING:
    from hil.protocol.secoc import Session
    from hil.protocol.sender import Sender
    from hil.run.keys import RunAuth


class FaultHook(typing.Protocol):
    """A Python fault hook: the frame on its way to a node, the frame the node gets instead
    (the same, a new message: received frames are shared and never altered) or None (lost)."""

    def __call__(self, msg: can.Message, /) -> can.Message | None: ...


FrameNote = Callable[[can.Message, can.Message | None], None]
"""Told of each frame a hook saw and what it made of it (`FaultRecord.noter`)."""


class StepClock(typing.Protocol):
    """The step of the run (``hil sim``'s simulated clock)."""

    @property
    def step(self) -> int: ...


class FaultRecord:
    """What the hooks of `simulate` did: one record per frame dropped or replaced, with its
    step and the node it was on its way to (``recorder``: kept from the log on purpose), in
    an `EventSpool` (fixed memory)."""

    def __init__(self, protocol: Protocol, clock: StepClock) -> None:
        self._protocol = protocol
        self._clock = clock
        self.records = EventSpool()

    def noter(self, role: str) -> FrameNote:
        def note(msg: can.Message, out: can.Message | None) -> None:
            if out is msg:
                return
            spec = self._protocol.spec_by_id(msg.arbitration_id)
            self.records.append(
                {
                    "t_s": round(self._clock.step * STEP_S, 6),
                    "step": self._clock.step,
                    "kind": "hook",
                    "target": role,
                    "node": role,
                    "frame": frame_dict(msg),
                    "id": msg.arbitration_id,
                    "message": spec.name if spec else None,
                    "action": "dropped" if out is None else "replaced",
                }
                | ({"gap": spec.name} if role == "recorder" and out is None and spec else {})
            )

        return note


class HookedBus:
    """A bus whose received frames pass through a hook (replace, or drop with None); `note`
    hears of each frame and what the hook made of it. A `NodeBus`; every other attribute is
    the wrapped bus's."""

    def __init__(self, bus: NodeBus, hook: FaultHook, note: FrameNote) -> None:
        self._bus = bus
        self._hook = hook
        self._note = note

    def recv(self, timeout: float | None = None) -> can.Message | None:
        while True:
            msg = self._bus.recv(timeout)
            if msg is None:
                return None
            out = self._hook(msg)
            self._note(msg, out)
            if out is not None:
                return out

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)

    def shutdown(self) -> None:
        self._bus.shutdown()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


def sender_of(protocol: Protocol, auth: RunAuth, role: str) -> tuple[Sender, Session | None]:
    """A `Sender` that signs as node `role` of a run with `auth` (a `hil.run.keys.RunAuth`),
    and its SecOC session (None without authentication): a hook that rewrites a frame of that
    node (a faulty actuator, a restarted sender) signs it as the node would, with the session's
    ``step`` set to the step it is in. Fault injection holds the key: it acts at the sender."""
    from hil.protocol import Sender

    config = auth.config(role, protocol)
    session = config.session() if config is not None else None
    return Sender(protocol, session), session
