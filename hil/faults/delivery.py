"""Faults on delivery to one node: its bus port (`FaultPort`, a `hil.transport.guard.GuardedBus`).

Every frame on its way to the node passes the port's faults: ``drop`` (random loss at `rate`,
seeded: the same frames in ``hil sim`` and lockstep), ``delay`` (held back `delay_s`; in
lockstep and ``hil sim`` whole steps, at least one: a frame of step k reaches the node after
the tick of step k + d); attacks from outside (`hil.faults.attack`) enter here too, after each
tick, and a node that is down (`hil.faults.process`) gets nothing. Time is the step a frame
belongs to (the plant's frames precede the tick of their step, the others follow it), from the
ticks that pass the port, or the node's own step (the plant, which sends the ticks); in
realtime it is the node's wall time. A frame withheld from a node it waits for is said to the
node (`withheld`), so a lockstep step is not held up by a frame that cannot come.

With SecOC, the crypto PDU of a secured I-PDU collection shares its message's fate
(`Protocol.authentic_of`): dropped, blacked out, held and let out with it, one fault event for both.
The tick and its crypto PDU are the rig's clock (`clock_messages`): no delivery fault acts on
them, and the tick's crypto PDU belongs to the tick's step.
"""

from __future__ import annotations

import random
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import can

from firmware_sim.timebase import STEP_S
from hil.faults.plan import FaultPlan
from hil.faults.record import FaultLog
from hil.faults.spec import FaultSpec
from hil.protocol import FrameError, Protocol
from hil.protocol.messages import HilTick
from hil.protocol.timebase import TICK
from hil.transport.guard import GuardedBus, RxError

if TYPE_CHECKING:
    from hil.faults.attack import Attackers


def since_first_tick(clock: PortClock) -> Callable[[], float]:
    """Wall time from the first tick the port saw (-1 before it): a realtime follower's time."""

    def now() -> float:
        t0 = clock.first_tick_at
        return -1.0 if t0 is None else time.monotonic() - t0

    return now


def clock_messages(protocol: Protocol) -> set[str]:
    """The rig's clock (the tick and, with SecOC, its crypto PDU) and the recorder's
    acknowledgement: no delivery fault acts on them."""
    return {*protocol.with_crypto(TICK), "HIL_LogAck"}


class PortClock:
    """The step a received frame belongs to, from the ticks seen (lockstep followers, the
    recorder), the node's own step (`own_step`: the plant) or wall time (`wall`: realtime)."""

    def __init__(
        self,
        protocol: Protocol,
        own_step: Callable[[], int] | None = None,
        wall: Callable[[], float] | None = None,
    ) -> None:
        self.protocol = protocol
        self.tick_id = protocol.spec(TICK).frame_id
        tick_pdu = protocol.secured.get(TICK)
        self.tick_ids = {self.tick_id} | (
            {tick_pdu.crypto_id} if tick_pdu is not None and tick_pdu.crypto_name else set()
        )
        """The tick and its crypto PDU (SecOC): both of the tick's step."""
        self.master_ids = {
            protocol.spec(n).frame_id for n in protocol.sent_by("PLANT")
        } - self.tick_ids
        """The plant's frames that precede the tick of their step."""
        self.own_step = own_step
        self.wall = wall
        self.last_tick = -1
        self.first_tick_at: float | None = None
        """Realtime followers: when the first tick came (their time counts from the run's start)."""

    def observe(self, msg: can.Message) -> bool:
        """Follow the ticks; True for a tick of a new step."""
        if msg.arbitration_id != self.tick_id or msg.is_error_frame:
            return False
        try:
            tick = self.protocol.decode(msg.arbitration_id, msg.data).message
        except FrameError:
            return False
        assert isinstance(tick, HilTick)  # the tick's id decodes as one (`bind_all`)
        if tick.run_state != 0 or tick.step_index == self.last_tick:
            return False
        if self.first_tick_at is None:
            self.first_tick_at = time.monotonic()
        self.last_tick = tick.step_index
        return True

    def step_of(self, msg: can.Message | None) -> int:
        if self.wall is not None:
            return int(self.wall() / STEP_S + 1e-9)
        if self.own_step is not None:
            return self.own_step()
        if msg is not None and msg.arbitration_id in self.master_ids:
            return self.last_tick + 1
        return max(self.last_tick, 0)

    def time_of(self, msg: can.Message | None) -> float:
        if self.wall is not None:
            return self.wall()
        return self.step_of(msg) * STEP_S

    @property
    def now_step(self) -> int:
        return self.step_of(None)


class FaultPort(GuardedBus):
    """A node's guarded bus with its delivery faults (see the module docstring)."""

    def __init__(
        self,
        bus: can.BusABC,
        role: str,
        plan: FaultPlan,
        clock: PortClock,
        log: FaultLog,
        **kwargs: Any,
    ) -> None:
        super().__init__(bus, **kwargs)
        self.role = role
        self.plan = plan
        self.port_clock = clock
        self.fault_log = log
        self.hil_protocol = plan.protocol
        self.withheld: Callable[[str], None] = lambda name: None
        """Told of every input frame kept from the node (the node does not wait for it)."""
        self.attacks: Attackers | None = None
        """`hil.faults.attack.Attackers` of the run (frames from outside), or None."""
        inputs = set(self.hil_protocol.received_by(role.upper())) - clock_messages(
            self.hil_protocol
        )
        self._inputs = {self.hil_protocol.spec(n).frame_id: n for n in inputs}
        self._faults: list[tuple[FaultSpec, random.Random]] = [
            (s, random.Random(s.seed_for(plan.run_seed))) for s in plan.delivery_for(role)
        ]
        self._blackouts = [s for s in plan.of(("blackout",)) if plan.sender_of(s) == role]
        self._own = {
            self.hil_protocol.spec(n).frame_id: n for n in self.hil_protocol.sent_by(role.upper())
        }
        self._own_ids = frozenset(self._own)
        self._linked = self.hil_protocol.authentic_of
        self._fate: dict[str, tuple[str, FaultSpec]] = {}
        """A collection message whose last frame a fault dropped, held or blacked out: its
        crypto PDU, which follows it, goes the same way."""
        self._ready: deque[can.Message] = deque()
        self._step_seen = -1
        self._delayed: deque[tuple[float, can.Message]] = deque()  # realtime
        self._held: dict[str, deque[tuple[float, can.Message]]] = {}  # lockstep
        down = plan.down(role)
        self.down = down
        self.dormant_until = 0
        """A restarted node's fresh instance: frames of earlier steps are not for it."""
        self.dead = False
        self._up_said = False
        """Set once the node is down (killed): it receives nothing more."""
        self._filtered_when_down: int | None = None

    @property
    def filtered(self) -> int:
        """The frames the bus's acceptance filter kept from the node while it was up
        (`hil.transport.local.LocalBus`'s acceptance filter; its ``rx_ignored``), 0 on a bus without one."""
        if self._filtered_when_down is not None:
            return self._filtered_when_down
        return getattr(self.bus, "filtered", 0)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        while True:
            clock = self.port_clock
            if clock.own_step is not None and clock.own_step() != self._step_seen:
                self._step_seen = clock.own_step()  # the plant: its new step has begun
                self._after_tick(self._step_seen)
            self._release()
            if self._ready:
                return self._ready.popleft()
            msg = super().recv(self._wait(timeout))
            if msg is None:
                self._release()
                return self._ready.popleft() if self._ready else None
            new_step = self.port_clock.observe(msg)
            if self._down_at(msg):
                continue
            out = self._deliver(msg)
            if new_step and clock.own_step is None:
                self._after_tick(clock.last_tick)
            if out is not None:
                return out
            timeout = 0.0 if timeout is not None and timeout <= 0.0 else timeout

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """A blacked-out message does not reach the wire (the sender's counter went on)."""
        if self._blackouts:
            name = self._own.get(msg.arbitration_id)
            if name is not None:
                clock = self.port_clock
                step = (
                    clock.step_of(None) if clock.own_step is not None else max(clock.last_tick, 0)
                )
                t = clock.wall() if clock.wall is not None else step * STEP_S
                linked = self._linked.get(name)
                if linked is not None:  # a crypto PDU: where its message went (one event)
                    if self._fate.pop(linked, None) is not None:
                        return
                else:
                    self._fate.pop(name, None)
                    for spec in self._blackouts:
                        if spec.message == name and spec.active(t):
                            self.fault_log.add(spec, step, t, msg, gap=name)
                            self._fate[name] = ("blackout", spec)
                            return
        super().send(msg, timeout)

    def _wait(self, timeout: float | None) -> float | None:
        """Realtime: wake up for the next delayed frame."""
        if not self._delayed or self.port_clock.wall is None:
            return timeout
        until = max(0.0, self._delayed[0][0] - self.port_clock.wall())
        return until if timeout is None else min(timeout, until)

    def _down_at(self, msg: can.Message) -> bool:
        step = self.port_clock.step_of(msg)
        if self.dormant_until and step < self.dormant_until:
            return True
        if self.dormant_until and not self._up_said:
            self._up_said = True
            self._note_process(step, "started again (a fresh instance)")
        if self.dead:
            return True
        if self.down is not None and self.dormant_until == 0 and step >= self.down[0]:
            self.dead = True
            self._filtered_when_down = self.filtered
            self._note_process(step, "down")
            return True
        return False

    def _note_process(self, step: int, what: str) -> None:
        for spec in self.plan.of(("kill", "restart")):
            if spec.node == self.role:
                self.fault_log.add(spec, step, step * STEP_S, None, event=what)

    def _deliver(self, msg: can.Message) -> can.Message | None:
        name = self._inputs.get(msg.arbitration_id)
        if name is None or not self._faults or msg.is_error_frame:
            return msg
        if msg.arbitration_id in self._own_ids:
            return msg  # an echo (or an intruder): the node judges it
        linked = self._linked.get(name)  # a crypto PDU: the message it authenticates
        if linked is not None:
            return self._follow(name, linked, msg)
        self._fate.pop(name, None)
        t = self.port_clock.time_of(msg)
        for spec, rng in self._faults:
            if spec.message not in (None, name) or not spec.active(t):
                continue
            step = self.port_clock.step_of(msg)
            if spec.kind == "drop":
                assert spec.rate is not None  # a drop's rate is required
                if rng.random() >= float(spec.rate):
                    continue
                self.fault_log.add(spec, step, t, msg)  # its crypto PDU: the same event
                self._fate[name] = ("drop", spec)
                self.withheld(name)
                return None
            elif spec.kind == "delay":
                self.fault_log.add(spec, step, t, msg)
                self._fate[name] = ("delay", spec)
                return self._delay(name, msg, spec)
        return self._flush(name, msg)

    def _follow(self, name: str, linked: str, msg: can.Message) -> can.Message | None:
        """A crypto PDU goes where its message's last frame went (dropped, held or through),
        whatever the time: it follows the frame it authenticates (no event of its own)."""
        kind, spec = self._fate.pop(linked, (None, None))
        if kind == "drop":
            self.withheld(name)
            return None
        if kind == "delay":
            assert spec is not None  # a delay's fate names it
            return self._delay(name, msg, spec)
        return self._flush(name, msg)

    def _delay(self, name: str, msg: can.Message, spec: FaultSpec) -> can.Message | None:
        """Hold `msg` back. Lockstep: a delay line per message, each frame of it that arrives
        lets out the frames now due (a node sees the frame of step k - d where it would see
        that of step k); realtime: out when its time has come (`_release`)."""
        if self.port_clock.wall is not None:
            self._delayed.append((self._due(msg, spec), msg))
            self.withheld(name)
            return None
        line = self._held.setdefault(name, deque())
        line.append((self._due(msg, spec), msg))
        step = self.port_clock.step_of(msg)
        out = None
        while line and line[0][0] <= step:
            if out is not None:
                self._expired(name, out, "older than the frame let out")
            out = line.popleft()[1]
        if out is None:
            self.withheld(name)
        return out

    def _flush(self, name: str, msg: can.Message) -> can.Message:
        """After a delay the frames still held are lost (a delay line switched off): one frame
        per frame received, so a lockstep node never gets a burst of stale inputs."""
        line = self._held.get(name) if self._held else None
        while line:
            self._expired(name, line.popleft()[1], "still held when the delay ended")
        return msg

    def _expired(self, name: str, msg: can.Message, why: str) -> None:
        if name in self._linked:
            return  # a crypto PDU: lost with its message (one event)
        step = self.port_clock.step_of(msg)
        for spec, _ in self._faults:
            if spec.kind == "delay" and (spec.message in (None, name)):
                self.fault_log.add(spec, step, self.port_clock.time_of(msg), msg, lost=why)
                return

    def _due(self, msg: can.Message, spec: FaultSpec) -> float:
        assert spec.delay_s is not None  # a delay's delay_s is required
        delay = float(spec.delay_s)
        if self.port_clock.wall is not None:
            return self.port_clock.wall() + delay
        return self.port_clock.step_of(msg) + max(1, round(delay / STEP_S))

    def _release(self) -> None:
        if not self._delayed:
            return
        clock = self.port_clock
        now = clock.wall() if clock.wall is not None else clock.now_step
        while self._delayed and self._delayed[0][0] <= now + 1e-9:
            self._ready.append(self._delayed.popleft()[1])

    def _after_tick(self, step: int) -> None:
        """After the tick of a new step: the delayed frames due, then the attackers' frames."""
        self._release()
        if self.attacks is None:
            return
        for frame in self.attacks.frames(step):
            if frame.is_error_frame:
                self._count(RxError.ERROR_FRAME, f"injected at step {step}")
                if not self.pass_error_frames:
                    continue
            self._ready.append(frame)
