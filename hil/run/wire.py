"""A classic CAN bus's timing in the loop (``run.wire``, ``--wire can500k``): `WireTap`, `WirePort`.

Without it the rig's buses deliver every frame at once. With it every frame of a ``hil sim``
or lockstep run occupies a wire at the bitrate for its bits (`hil.transport.can_wire.Wire`:
stuffing from its own bits, each node's frames in its order, the heads of the nodes' queues
arbitrating by id, a full transmit queue losing frames), in simulated time:

- the plant hands its step-k frames to its controller at k * 10 ms, the ECU at
  k * 10 ms + `PHASE_S` ["ECU"] (3 ms) and the TCU at + 5 ms: the nodes' 10 ms tasks, phased
  as a bench's; frames from outside (`hil.faults.attack`: a flood, spoofed frames, error
  frames) at their own times (a source's n-th frame at n / rate);
- a node steps with what the wire delivered by its phase: the ECU with the frames delivered by
  k * 10 ms + 3 ms, the TCU by + 5 ms, the plant's step k+1 by (k+1) * 10 ms; a frame
  delivered later reaches it at its next step (late), a frame lost never;
- the tick is the rig's clock: it releases each follower at its phase (as a real node's own
  timer fires whatever the bus does) and its frame occupies the wire and is logged like any
  other; the recorder's ``HIL_LogAck`` is the rig's, not the wire's (it passes at once);
- the log holds the frames as a logger on the wire sees them: in delivery order, at their
  delivery times;
- a frame that carries the host's timing (``TCU_Diag``'s StepTime and DeadlineMisses,
  `hil.analysis.trace.TIMING_SIGNALS`) takes the wire for its worst-case bits: its own stuff
  bits would make a run's timing depend on the host's.

Every port of a run (each node's, the recorder's) keeps its own copy of the wire and feeds it
the same frames in the same step order, so each receiver sees the deliveries one wire would
make, exactly as every port builds the same attack frames (`hil.faults.attack`): ``hil sim``
and a lockstep run of processes get the same deliveries, frame by frame. A port knows when
every frame offered before a node's phase is in from the DBC's schedule
(`hil.analysis.audit.StepSchedule`: which messages each node sends at each step); a frame a
fault keeps off the wire is not waited for, and a sender silent for `WAIT_S` (a killed node)
is not waited for either (``steps_closed_early`` in ``wire.json`` counts such steps: a run with
any is no longer the same as ``hil sim``). The recorder's copy writes ``wire.json``: bus load, latency per
message (p50/p99/max), frames late and lost (per message; the totals count the rig's, not those
from outside).
"""

from __future__ import annotations

import json
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from firmware_sim.timebase import STEP_S
from hil.analysis.audit import StepSchedule
from hil.analysis.trace import TIMING_SIGNALS
from hil.errors import UsageError
from hil.faults.attack import Attackers
from hil.node.foreign import OwnFrames, bus_echoes
from hil.protocol import FrameError, Protocol
from hil.protocol.messages import HilLogAck, HilTick
from hil.protocol.timebase import TICK
from hil.transport.can_wire import Offer, Wire

__all__ = [
    "FILE",
    "PHASE_S",
    "TX_QUEUE_FRAMES",
    "WAIT_S",
    "WireError",
    "WirePort",
    "WireTap",
    "tap_for",
]


class WireError(UsageError, ValueError):
    """A wire model asked for where it cannot run (a realtime run, a restarted node)."""


FILE = "wire.json"
PHASE_S = {"PLANT": 0.0, "ECU": 0.003, "TCU": 0.005}
"""When each node hands its step's frames to its controller, from the step's start: the ECU
after the plant's frames (about 3 ms of them with SecOC at 500 kbit/s), the TCU after the
ECU's, the TCU's done well before the next step."""
ERROR_FRAME = "error frame"
"""The statistics' name of an error frame on the wire."""
TX_QUEUE_FRAMES = 16
"""Each sender's transmit queue (frames): more than the plant's 12 per step."""
WAIT_S = 1.0
"""A process run's port waits this long (wall time) for a sender's frames of a step before it
closes the step without them (a killed node); ``hil sim`` waits not at all."""
NEEDS = {
    "ECU": (("PLANT", 0), ("TCU", -1)),
    "TCU": (("PLANT", 0), ("ECU", 0)),
    "PLANT": (("ECU", 0), ("TCU", 0)),
    "RECORDER": (("PLANT", 0), ("ECU", 0), ("TCU", 0)),
}
"""The frames a port must have before it closes step k (all those offered before the node's
phase), by role: (sender, step offset). The node's own are in by then; the TCU's frames of
step k-1 may come after the tick of step k (the plant waits only for its clutch command)."""


class WireTap:
    """One port's copy of the run's wire (see the module docstring).

    `sent` takes the node's own frames, `received` what the bus brings; both return the frames
    now delivered to the node, in order, at their delivery times. `closed(k)`: the node's step
    k has its inputs (all that will come by its phase)."""

    def __init__(
        self,
        protocol: Protocol,
        role: str,
        bitrate: int,
        *,
        authenticated: bool,
        attackers: Attackers | None = None,
        absent: Callable[[int], frozenset[str]] | None = None,
        wait_s: float = 0.0,
        label: str = "",
    ) -> None:
        self.role = role.upper()
        self._follower = self.role in ("ECU", "TCU")
        """A follower's tick comes with its step's inputs (held until the step closes)."""
        self.label = label or f"{bitrate} bit/s"
        self.wire = Wire(
            bitrate,
            tx_queue_frames=TX_QUEUE_FRAMES,
            worst_case_ids=frozenset(protocol.spec(m).frame_id for m, _ in TIMING_SIGNALS),
        )
        self.wire.on_lost = self._gap
        self._gap_steps: dict[str, list[list[int]]] = {}
        """The steps whose frame of a message the wire lost or delivered after the step (closed
        ranges): the log's gaps that are the wire's, not the rig's."""
        self.schedule = StepSchedule(protocol, authenticated=authenticated)
        self.protocol = protocol
        self.attackers = attackers
        self.absent = absent
        self.wait_s = wait_s
        self._name = {s.frame_id: s.name for s in protocol.specs.values()}
        self._sender_of = {s.name: s.senders[0] for s in protocol.specs.values() if s.senders}
        self._tick_id = protocol.spec(TICK).frame_id
        self._tick_ids = {protocol.spec(n).frame_id for n in protocol.with_crypto(TICK)}
        self._rig_ids = {protocol.spec(n).frame_id for n in protocol.with_crypto(HilLogAck.NAME)}
        self._expected: dict[tuple[str, int], frozenset[str]] = {}
        self._arrived: dict[tuple[str, int], set[str]] = {}
        self.last_tick = -1
        """The newest step whose tick this port has seen (the plant: sent)."""
        self.closed_step = -1
        self._forced: set[int] = set()
        self._pending_since: float | None = None
        self._held: list[can.Message] = []
        """A follower's tick (and its crypto PDU), released with its step's inputs."""
        self._due: deque[tuple[float, Offer]] = deque()
        self._late: Counter[str] = Counter()
        self._backlog: list[can.Message] = []
        """Frames delivered by a step closed on the way (the plant moving on)."""
        self.out: deque[can.Message] = deque()
        """Delivered, not yet handed to the node (`WirePort`)."""
        self._ending: int | None = None
        """The last step, once the end-of-run tick came."""
        self.finished = False

    # -- what goes on the wire --------------------------------------------------------------
    def sent(self, msg: can.Message) -> list[can.Message]:
        """The node's own frame (it goes on the wire from the node's queue)."""
        if msg.arbitration_id in self._rig_ids and not msg.is_extended_id:
            return []
        if self.role == "PLANT":
            if msg.arbitration_id == self._tick_id:
                return self._tick(msg, own=True)
            if msg.arbitration_id in self._tick_ids:  # the tick's crypto PDU: the tick's step
                return self._tick_pdu(msg, own=True)
            self._close_before(self.last_tick + 1)
            self._offer(msg, "PLANT", self.last_tick + 1)
        else:
            self._offer(msg, self.role, max(self.closed_step, 0))
        return self._progress()

    def received(self, msg: can.Message) -> list[can.Message]:
        """A frame from the bus: on the wire at its sender's time; the frames now delivered."""
        if self.finished:  # after the end: straight through the wire
            self._offer(msg, "outside", self.last_tick, error=msg.is_error_frame)
            return self._drain()
        if msg.is_error_frame:
            self._offer(msg, "outside", self.last_tick, error=True)
        elif msg.arbitration_id in self._rig_ids and not msg.is_extended_id:
            return [self._now(msg)]  # the recorder's acknowledgement: the rig's, at once
        elif msg.arbitration_id == self._tick_id and not msg.is_extended_id:
            return self._tick(msg, own=False)
        else:
            name = self._name.get(msg.arbitration_id) if not msg.is_extended_id else None
            sender = self._sender_of.get(name, "outside") if name is not None else "outside"
            if self.last_tick < 0 and sender != "PLANT":
                return [self._now(msg)]  # before the run's first tick (a bench's join): no wire
            if msg.arbitration_id in self._tick_ids and sender == "PLANT":
                return self._tick_pdu(msg, own=False)
            self._offer(msg, sender, self.last_tick + (sender == "PLANT"))
        return self._progress()

    def _tick_pdu(self, msg: can.Message, *, own: bool) -> list[can.Message]:
        """The tick's crypto PDU: on the wire at the tick's step; a follower's held with it."""
        self._offer(msg, "PLANT", max(self.last_tick, self._ending or 0))
        if self._follower and not own:
            self._held.append(msg)
        return self._progress()

    def _now(self, msg: can.Message) -> can.Message:
        """A frame passed at once, at the simulated time (a log never mixes in wall time)."""
        msg.timestamp = max(self.last_tick, 0) * STEP_S
        return msg

    def _tick(self, msg: can.Message, *, own: bool) -> list[can.Message]:
        try:
            tick = self.protocol.decode(msg.arbitration_id, msg.data).message
        except FrameError:  # not the rig's tick: a frame from outside
            self._offer(msg, "outside", self.last_tick)
            return self._progress()
        assert isinstance(tick, HilTick)  # the tick's id decodes as one
        k = tick.step_index
        if tick.run_state != 0:  # the end: the last step's frames in, then the wire empties
            self._ending = max(k, self.last_tick)
            self._offer(msg, "PLANT", self._ending)
            if self._follower and not own:
                self._held.append(msg)
            return self._progress()
        if k > self.last_tick:
            if own:
                self._close_before(k)
            self.last_tick = k
            self._attacks(k)
        self._offer(msg, "PLANT", k)
        if self._follower and not own:
            self._held.append(msg)
        return self._progress()

    def _offer(self, msg: can.Message, sender: str, step: int, *, error: bool = False) -> None:
        name = (
            ERROR_FRAME
            if error
            else self._name.get(msg.arbitration_id, f"0x{msg.arbitration_id:03X}")
        )
        t = max(step, 0) * STEP_S + PHASE_S.get(sender, 0.0)
        if sender == "outside":
            t = max(t, self.wire.now)
        self.wire.offer(
            Offer(
                t, msg.arbitration_id, bytes(msg.data), name, msg.is_extended_id, sender, error, msg
            )
        )
        if sender in PHASE_S and not error:
            self._arrived.setdefault((sender, step), set()).add(name)

    def _attacks(self, step: int) -> None:
        if self.attackers is None:
            return
        for t, source, frame in self.attackers.timed(step):
            name = (
                ERROR_FRAME
                if frame.is_error_frame
                else f"attack {source}: 0x{frame.arbitration_id:03X}"
            )
            self.wire.offer(
                Offer(t, frame.arbitration_id, bytes(frame.data), name, False, f"attack {source}",
                      frame.is_error_frame, frame)
            )  # fmt: skip

    def _gap(self, offer: Offer) -> None:
        if offer.sender not in PHASE_S:
            return  # a frame from outside: no step of the rig's
        step = int(offer.t_s / STEP_S + 1e-9)
        ranges = self._gap_steps.setdefault(offer.name, [])
        last = ranges[-1] if ranges else None
        if last is not None and last[0] - 1 <= step <= last[1] + 1:
            last[0], last[1] = min(last[0], step), max(last[1], step)
        else:
            ranges.append([step, step])

    # -- when a node's step has its inputs ----------------------------------------------------
    def _complete(self, sender: str, step: int) -> bool:
        if step < 0:
            return True
        key = (sender, step)
        expected = self._expected.get(key)
        if expected is None:
            names = self.schedule.expected(step)
            expected = frozenset(n for n in names if self._sender_of.get(n) == sender)
            if self.absent is not None:
                expected -= self.absent(step)
            self._expected[key] = expected
        return self._arrived.get(key, set()) >= expected

    def _closable(self, step: int) -> bool:
        if step > self.last_tick:
            return False
        return all(self._complete(s, step + offset) for s, offset in NEEDS[self.role])

    def _horizon(self, step: int) -> float:
        if self.role in PHASE_S and self.role != "PLANT":
            return step * STEP_S + PHASE_S[self.role]
        return (step + 1) * STEP_S

    def _close(self, step: int) -> list[can.Message]:
        until = self._horizon(step)
        self._due.extend(self.wire.advance(until))
        out = self._release(until)
        out.extend(self._held)
        self._held.clear()
        self.closed_step = step
        self._pending_since = None
        for key in [k for k in self._arrived if k[1] < step - 2]:
            del self._arrived[key]
            self._expected.pop(key, None)
        return out

    def _release(self, until: float) -> list[can.Message]:
        out = []
        due = self._due
        while due and due[0][0] <= until + 1e-12:
            t, offer = due.popleft()
            step = int(offer.t_s / STEP_S + 1e-9)
            if t > (step + 1) * STEP_S + 1e-12:
                self._late[offer.name] += 1
                self._gap(offer)
            msg = offer.item
            if offer.sender == self.role:
                continue  # the node's own frame
            if self._follower and offer.sender == "PLANT" and offer.frame_id in self._tick_ids:
                continue  # a follower's tick came with its step (`_held`)
            msg.timestamp = t
            out.append(msg)
        return out

    def _close_before(self, step: int) -> None:
        """Close every step before `step` (the plant moved on: it has what it will get)."""
        while self.closed_step < step - 1 and self.last_tick >= self.closed_step + 1:
            if not self._closable(self.closed_step + 1):
                self._forced.add(self.closed_step + 1)
            self._backlog.extend(self._close(self.closed_step + 1))

    def _progress(self) -> list[can.Message]:
        out, self._backlog = self._backlog, []
        while self._closable(self.closed_step + 1):
            out.extend(self._close(self.closed_step + 1))
        if self._ending is not None and (
            self.closed_step >= self._ending or self._follower
        ):  # a follower stops at the end: it waits for no frame of the last step
            out.extend(self._drain())
        elif self.closed_step < self.last_tick and self._pending_since is None:
            self._pending_since = time.monotonic()
        return out

    def overdue(self) -> list[can.Message]:
        """Close the pending step without the frames that did not come in `wait_s`."""
        if self.finished or self.closed_step >= max(self.last_tick, self._ending or -1):
            return []
        since = self._pending_since
        if since is not None and time.monotonic() - since < self.wait_s:
            return []
        self._forced.add(self.closed_step + 1)
        return self._close(self.closed_step + 1) + self._progress()

    def closed(self, step: int) -> bool:
        return self.finished or self.closed_step >= step

    def complete(self, step: int) -> bool:
        """Step `step` closed with every sender's frames (not after `wait_s`)."""
        return self.closed(step) and step not in self._forced

    def finish(self) -> list[can.Message]:
        """A cut run's end (the recorder stopped): the wire sends what it still holds."""
        if self.finished:
            return []
        return self._drain()

    def _drain(self) -> list[can.Message]:
        """The run is over: the wire sends everything it holds (no step of the run is left)."""
        out, self._backlog = self._backlog, []
        self._due.extend(self.wire.drain())
        out.extend(self._release(float("inf")))
        out.extend(self._held)
        self._held.clear()
        self.finished = True
        self.closed_step = max(self.closed_step, self.last_tick)
        return out

    # -- what it did --------------------------------------------------------------------------
    def summary(self, duration_s: float) -> dict[str, Any]:
        """The wire's figures over a run of `duration_s`: ``wire.json``."""
        figures = self.wire.stats.figures(self.label, max(duration_s, STEP_S))
        for name, row in figures["messages"].items():
            row["late"] = self._late.get(name, 0)
        rig = [r for n, r in figures["messages"].items() if self._sender_of.get(n) in PHASE_S]
        return {
            **figures,
            "late": sum(r["late"] for r in rig),
            "lost": sum(r["lost"] for r in rig),
            "gap_steps": {n: _merged(r) for n, r in sorted(self._gap_steps.items())},
            "steps_closed_early": len(self._forced),
            "gap_window": [-1, TX_QUEUE_FRAMES],
        }

    def write(self, run_dir: Path, duration_s: float) -> dict[str, Any]:
        summary = self.summary(duration_s)
        (run_dir / FILE).write_text(json.dumps(summary, indent=1) + "\n")
        return summary


def _merged(ranges: list[list[int]]) -> list[list[int]]:
    out: list[list[int]] = []
    for a, b in sorted(ranges):
        if out and a <= out[-1][1] + 1:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return out


class WirePort:
    """A node's bus behind its copy of the wire: what it sends goes on the wire, what it
    receives comes when the wire delivers it (`WireTap`); everything else is the bus's."""

    echoes_own_frames = False

    def __init__(self, bus: Any, tap: WireTap) -> None:
        self.bus = bus
        self.tap = tap
        self._out = tap.out  # shared by a reopened bus's port
        self._own = OwnFrames() if bus_echoes(bus) else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._own is not None:
            self._own.sent(msg)
        self.bus.send(msg, timeout)  # on this port's copy of the wire once it is on the bus
        self._out.extend(self.tap.sent(msg))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._out:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            wait = self.tap.wait_s if remaining is None else min(remaining, self.tap.wait_s)
            msg = self.bus.recv(wait)
            if msg is None:
                self._out.extend(self.tap.overdue())
                if not self._out and remaining is not None and remaining <= 0.0:
                    return None
                continue
            if self._own is not None and self._own.is_echo(msg):
                continue
            self._out.extend(self.tap.received(msg))
        return self._out.popleft()

    def gate(self, step: int) -> bool:
        """The node's step `step` has its inputs and the port has handed them all over."""
        return not self._out and self.tap.closed(step)

    def shutdown(self) -> None:
        self.bus.shutdown()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.bus, name)


def ack_time(step: int) -> float:
    """When a wire run's log holds the recorder's acknowledgement of `step`: at the step's end,
    after what the wire delivered by then (the acknowledgement is the rig's, not the wire's)."""
    return (step + 1) * STEP_S


def refuse_on_wire(plan: Any, clock: str = "lockstep") -> None:
    """Where a wire model cannot run: a realtime run (its time is simulated), a restarted node
    (its fresh instance would join with no copy of the wire's past)."""
    if clock != "lockstep":
        raise WireError(
            "run.wire: the CAN wire model runs in simulated time: hil sim or --clock lockstep"
        )
    for spec in plan.specs:
        if spec.kind == "restart":
            raise WireError(f"{spec.text}: a restarted node cannot run on a wire model (run.wire)")


def tap_for(
    role: str, scenario: Any, plan: Any, *, authenticated: bool, wait_s: float
) -> WireTap | None:
    """Port `role`'s copy of the scenario's wire (None without ``run.wire``)."""
    bitrate = scenario.run.wire_bitrate
    if bitrate is None:
        return None
    return WireTap(
        plan.protocol, role, bitrate, authenticated=authenticated, label=scenario.run.wire,
        absent=lambda step: plan.absent("recorder", step), wait_s=wait_s,
    )  # fmt: skip
