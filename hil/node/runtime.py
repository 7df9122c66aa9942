"""Node runtime: one bus, the protocol, one adapter (firmware or plant), a clock.

A node keeps the latest valid message of each input (the `hil.node.inbox.Inbox`), watches receive
timeouts derived from the DBC cycle times, runs its adapter's step (`hil.node.adapters.base`) with a
`StepContext` and sends the typed messages it returns.

Clocks (docs/architecture.md, "The clocks"):

- ``realtime``: the node's own 10 ms task with absolute release times (no drift). Step jitter
  (release lateness) is recorded; a step that ends after the next release is a deadline miss,
  and releases that are already past are skipped (each counted as a miss), never bunched.
- ``lockstep``: the plant is the master. Each step it sends its sensor frames, then
  ``HIL_Tick``; ECU and TCU step when the tick (and, for the TCU, the ECU's frame of the same
  step) has arrived, and reply; the plant advances when it has the replies, or after a timeout
  that is counted as a fault (on a wire model, when its port closes the step). The same methods
  drive the in-process co-simulation.
"""

from __future__ import annotations

import json
import os
import secrets
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO, cast

import can

from hil.errors import RunFailure
from hil.node.adapters.base import STEP_S, Adapter, Frames, StepContext
from hil.node.clock import Clock
from hil.node.foreign import ForeignRigError, Intruders, OwnFrames, bus_echoes
from hil.node.inbox import TIMEOUT_CYCLES, Inbox
from hil.node.join import FollowerJoin, before_first_tick, join_of
from hil.node.stats import EVENTS_KEPT, NodeStats
from hil.node.wiring import SATURATED
from hil.protocol import Decoded, Protocol, Receiver, RejectReason, Sender
from hil.protocol.join import JOIN_MESSAGES
from hil.protocol.messages import HilLogAck, HilTick
from hil.protocol.protocol import require_rig_tick
from hil.protocol.secoc import AuthConfig
from hil.protocol.timebase import TICK
from hil.protocol.values import RunState
from hil.transport.guard import GuardedBus

PHASE_SLEW_S = 0.001
"""Realtime followers: the largest move of the next release toward its place after a tick."""
RUN_ID_BITS = 16
"""Width of HIL_Tick.RunId."""
TICK_RESYNC_S = 3 * STEP_S
"""A follower that has accepted no tick for this long takes the next one as a new sequence."""


def new_run_id() -> int:
    """A run id drawn at random (HIL_Tick.RunId): two runs on one bus tell each other apart."""
    return secrets.randbelow(1 << RUN_ID_BITS)


LOG_ACK = HilLogAck.NAME

__all__ = ["EVENTS_KEPT", "STEP_S", "TICK", "TIMEOUT_CYCLES", "Adapter", "Frames"]
__all__ += ["Inbox", "Node", "NodeStats"]


class PlantSilentError(RunFailure, TimeoutError):
    """A realtime follower heard no authentic tick for its idle timeout after it joined a run,
    and no end-of-run tick: the plant ended without one, or is gone."""


class FollowerSilentError(RunFailure, TimeoutError):
    """A lockstep plant had no reply from a follower for its follower timeout."""


NOT_THE_SENDERS = frozenset({RejectReason.MAC, RejectReason.FRESHNESS})
"""Rejections of a frame its sender did not send now: it does not end a lockstep wait."""


class Node:
    """A node on a bus. Drive it with `run` (own process) or `poll`/`master_*` (in-process)."""

    wait_log_ack = False
    """Lockstep master: the tick of step k waits for the recorder's HIL_LogAck of step k-1, the
    end of the run for that of the last step (`hil.run.recorder`)."""
    absent: Callable[[int], frozenset[str]] | None = None
    """Lockstep: the inputs a fault keeps off the wire at a step (`hil.faults`): not waited for."""
    idle_timeout_s: float = 30.0
    """A follower ends (`run`'s ``idle_timeout_s``) once no authentic tick came this long after
    it joined a run."""
    wire: Any = None
    """Lockstep on a CAN wire model (`hil.run.wire.WirePort`): a follower's tick comes with its
    step's inputs; the master's step ends when the port's ``gate(k)`` says."""
    follower_timeout_s: float | None = None
    """Lockstep plant: fail (`FollowerSilentError`, naming it) when a follower has not replied
    for this long; None: step on without it (`hil sim`, which cannot wait)."""

    def __init__(
        self,
        adapter: Adapter,
        bus: can.BusABC,
        protocol: Protocol,
        *,
        clock: Clock,
        log: TextIO | None = sys.stderr,
        reply_timeout_s: float = 2.0,
        wait_after_tick_s: float = 1.0,
        run_id: int | None = None,
        auth: AuthConfig | None = None,
    ) -> None:
        """`run_id`: the run's HIL_Tick.RunId (the master's is drawn if None; a follower's is
        then taken from the first tick). `auth`: SecOC keys and epoch (None: E2E only, the
        ``--no-auth`` rig)."""
        if run_id is not None and not 0 <= run_id < 1 << RUN_ID_BITS:
            raise ValueError(f"run id must be in [0, {(1 << RUN_ID_BITS) - 1}], got {run_id}")
        try:
            clock = Clock(clock)
        except ValueError:
            raise ValueError(
                f"clock must be one of {[c.value for c in Clock]}, got {clock!r}"
            ) from None
        self.adapter = adapter
        # the receive survives any datagram, frame or receive error (counted: `hil.transport.guard`)
        guarded = bus if isinstance(bus, GuardedBus) else GuardedBus(bus, name=type(bus).__name__)
        if guarded.say is None:
            guarded.say = self._say
        self.bus = guarded
        self.protocol = require_rig_tick(protocol)
        self.clock = clock
        inputs = [
            n
            for n in protocol.received_by(adapter.role)
            if n != TICK and n not in protocol.crypto_names and n not in JOIN_MESSAGES
        ]
        for name in (*adapter.wait_after_tick, *adapter.replies):
            if name not in inputs:
                raise ValueError(f"{adapter.role}: {name!r} is not a DBC input of this node")
        self.is_master = bool(adapter.replies)
        self.session = auth.session(self.is_master) if auth is not None else None
        self.join = join_of(protocol, adapter.role, self.session, self.is_master)
        """The SecOC join (`hil.node.join`)."""
        self._join_ids = self.join.ids.all if self.join is not None else frozenset()
        self._bench_master = self.is_master and auth is not None and auth.epoch is None
        """A plant that drew its own epoch (a bench): it waits for its followers to join."""
        self.receiver = Receiver(protocol, protocol.received_by(adapter.role), session=self.session)
        self.inbox = Inbox({n: protocol.spec(n).cycle_time_s for n in inputs})
        self.sender = Sender(protocol, self.session)
        self._last_step_us = 0.0
        self.stats = NodeStats(adapter.role, clock)
        self.log = log
        self.reply_timeout_s = reply_timeout_s
        self.wait_after_tick_s = wait_after_tick_s
        self.step_index = 0
        self.finished = False
        self.run_id = new_run_id() if run_id is None and self.is_master else run_id
        self._tick_ids = frozenset(
            protocol.spec(n).frame_id for n in (TICK, *protocol.crypto_names) if n.startswith(TICK)
        )
        self._tick_step = -1
        self._last_tick_s: float | None = None
        """The last tick accepted (a follower) or sent (the plant), monotonic."""
        self._last_reply: dict[str, float] = {}
        # what this node sent: its echoes are not foreign (a bus without echoes needs no record)
        self._own = OwnFrames() if bus_echoes(bus) else None
        self.intruders = Intruders(
            protocol, adapter.role, protocol.sent_by(adapter.role), authenticated=auth is not None
        )
        self._own_ids = frozenset(self.intruders.own_ids)
        self._intruder_said = -1.0
        # lockstep follower state
        self._tick: int | None = None
        self._tick_time = 0.0
        self._waiting: set[str] = set()
        # lockstep master with `wait_log_ack`: the last step the recorder acknowledged
        self._log_acked = -1
        self._t0 = time.monotonic()

    # -- common ---------------------------------------------------------------------------------
    def _say(self, text: str) -> None:
        if self.log is not None:
            print(f"{self.adapter.role}: {text}", file=self.log, flush=True)

    def _now_s(self) -> float:
        if self.clock == Clock.LOCKSTEP:
            return self.step_index * STEP_S
        return time.monotonic() - self._t0

    def handle(self, msg: can.Message) -> Decoded | None:
        """Check one received frame and put it in the inbox; returns it if accepted."""
        if msg.arbitration_id in self._own_ids and not msg.is_extended_id:
            if self._own is None or not self._own.is_echo(msg):
                self._intruder(msg)
            return None
        if msg.arbitration_id in self._join_ids:
            if self.join is not None and (reply := self.join.on_frame(msg)) is not None:
                self._send_frame(reply)
            return None
        decoded = self.receiver.accept(msg)
        if decoded is None:
            if self.receiver.last_error is None:  # held for its crypto PDU, or not watched
                return None
            if msg.arbitration_id not in self._tick_ids or not self._tick_sequence_lost():
                self._rejected(msg)
                return None
            decoded = self.receiver.accept(msg)  # the ticks' counter sequence starts again
            if decoded is None:
                return None
        if decoded.name == TICK:
            tick = cast(HilTick, decoded.message)
            self._check_run(tick)
            self._last_tick_s = time.monotonic()
            if tick.run_state is RunState.FINISHED:
                self.finished = True
            else:
                self._tick = self._tick_step = tick.step_index
                if self.session is not None:  # the freshness time base of this node
                    self.session.step = tick.step_index
                self._tick_time = time.monotonic()
                self._waiting = set(self.adapter.wait_after_tick) if self.wire is None else set()
                if self.absent is not None:
                    self._waiting -= self.absent(tick.step_index)
        else:
            self.inbox.put(decoded.name, decoded.message, self._now_s())
            self._waiting.discard(decoded.name)
        return decoded

    def _rejected(self, msg: can.Message) -> None:
        """An awaited input of this step came but was rejected: a lockstep node waits for it
        no longer (as ``hil sim``). Not for a frame that failed SecOC (`NOT_THE_SENDERS`): a
        forged or replayed one, whose sender's frame is still to come."""
        if self._waiting or getattr(self, "_replies", None):
            spec = self.protocol.spec_by_id(msg.arbitration_id)
            error = self.receiver.last_error
            if spec is not None and error is not None and error.reason not in NOT_THE_SENDERS:
                self.withheld(spec.name)

    def withheld(self, name: str) -> None:
        """A fault kept this step's `name` from the node (`hil.faults.delivery`): no wait for it
        (and, at the plant, its follower is not silent)."""
        if name in self._last_reply:
            self._last_reply[name] = time.monotonic()
        self._waiting.discard(name)
        replies = getattr(self, "_replies", None)
        if replies:
            replies.discard(name)

    def _intruder(self, msg: can.Message) -> None:
        """A frame of an own id this node did not send (`hil.node.foreign`): counted, or the end."""
        reason = self.intruders.judge(msg)  # raises for another rig, or a frame that may mix data
        now = time.monotonic()
        if now - self._intruder_said >= 1.0:  # rate-limited
            self._intruder_said = now
            self._say(f"intruder: 0x{msg.arbitration_id:03X} not sent by this node ({reason})")

    def _tick_sequence_lost(self) -> bool:
        """After a silence of `TICK_RESYNC_S`, an out-of-sequence tick starts a new sequence."""
        error = self.receiver.last_error
        if error is None or error.reason is not RejectReason.COUNTER_SEQUENCE:
            return False
        last = self._last_tick_s
        if last is not None and time.monotonic() - last <= TICK_RESYNC_S:
            return False
        rejected = self.receiver.stats.rejected  # the tick was no bad frame: uncounted
        rejected[RejectReason.COUNTER_SEQUENCE] -= 1
        if not rejected[RejectReason.COUNTER_SEQUENCE]:
            del rejected[RejectReason.COUNTER_SEQUENCE]
        self.receiver.resync(TICK)
        return True

    def _check_run(self, tick: HilTick) -> None:
        """The first tick gives a follower the run id (unless given); a tick of another is
        another rig on this bus: the node stops."""
        if self.run_id is None:
            self.run_id = tick.run_id
            self._say(f"run id {tick.run_id} (from the first HIL_Tick)")
        elif tick.run_id != self.run_id:
            raise ForeignRigError(
                f"{self.adapter.role}: HIL_Tick of run id {tick.run_id} (step {tick.step_index}) "
                f"on the bus of run {self.run_id}: another rig shares this bus"
            )

    def _send_frame(self, frame: can.Message) -> None:
        if self._own is not None:
            self._own.sent(frame)
        self.bus.send(frame)
        self.stats.tx_frames += 1

    def _challenge(self) -> None:
        """A follower without the epoch: its challenge, when one is due (`hil.node.join`)."""
        if isinstance(self.join, FollowerJoin) and (frame := self.join.due(time.monotonic())):
            self._send_frame(frame)

    def send(self, frames: Frames) -> None:
        """Send typed messages in order; sensor and log messages saturate (`hil.node.wiring.SATURATED`)."""
        send = self.bus.send
        own, encode = self._own, self.sender.frames
        for message in frames:
            for frame in encode(message, saturate=message.NAME in SATURATED):
                if own is not None:
                    own.sent(frame)
                send(frame)
                self.stats.tx_frames += 1

    @property
    def _own_run_id(self) -> int:
        """The master's run id (drawn at its start if not given)."""
        assert self.run_id is not None
        return self.run_id

    def do_step(self) -> None:
        if self.is_master and self.session is not None:  # the master's step is the time base
            self.session.step = self.step_index
        now = self._now_s()
        lost, back = self.inbox.supervise(now)
        for name in lost:
            self.receiver.resync(name, confirm=True)
            reaction = self.adapter.reactions.get(name, "safe reaction")
            self.stats.event(
                {"t_s": round(now, 3), "event": "timeout", "message": name, "reaction": reaction}
            )
            self._say(f"t={now:.2f} s: {name} timed out: {reaction}")
        for name in back:
            self.stats.event({"t_s": round(now, 3), "event": "recovered", "message": name})
            self._say(f"t={now:.2f} s: {name} is back")
        ctx = StepContext(self.step_index, now, self.stats.deadline_misses, self._last_step_us)
        start = time.perf_counter_ns()
        frames = self.adapter.step(self.inbox, ctx)
        self._last_step_us = (time.perf_counter_ns() - start) / 1000.0
        self.stats.step_us.add(self._last_step_us)
        self.send(frames)
        self.stats.steps += 1

    # -- lockstep follower (ECU, TCU) -----------------------------------------------------------
    def _step_on_tick(self) -> None:
        if self._waiting:
            self.stats.reply_timeouts += 1
            self._say(f"step {self._tick}: stepped without {', '.join(sorted(self._waiting))}")
        assert self._tick is not None  # a tick came (`_poll_follower`)
        self.step_index = self._tick
        self._tick = None
        self.do_step()

    def poll(self, timeout_s: float = 0.0, *, force: bool = False) -> bool:
        """Process received frames; step once when the tick (and the frames awaited after it) are in.

        Returns True if a step was taken. `timeout_s` = 0 processes only the frames already
        queued; `force` steps on a pending tick once the queue is empty even if an awaited frame
        is missing (the in-process co-simulation, where nothing more can arrive).
        """
        deadline = time.monotonic() + timeout_s if timeout_s > 0.0 else None
        recv = self.bus.recv
        while not self.finished:
            if self._tick is not None and not self._waiting:
                self._step_on_tick()
                return True
            # no clock reading per frame when only the queued frames are wanted
            remaining = 0.0 if deadline is None else deadline - time.monotonic()
            msg = recv(min(remaining, 0.05) if remaining > 0 else 0.0)
            if msg is not None:
                self.handle(msg)
                continue
            if self._tick is not None and (
                force or time.monotonic() - self._tick_time > self.wait_after_tick_s
            ):
                self._step_on_tick()
                return True
            if remaining <= 0:
                return False
        return False

    # -- lockstep master (plant) ----------------------------------------------------------------
    def master_begin(self, k: int) -> None:
        """Step k of the master: its frames, then the tick. With `wait_log_ack` the tick waits
        for the recorder's HIL_LogAck of step k-1: the recorder has logged every frame of a step
        before the next tick (it acknowledges step k-1 while the master computes step k)."""
        self.step_index = k
        self.do_step()
        if self.wait_log_ack and k > 0:
            self._await_log_ack(k - 1, self.reply_timeout_s)
        self._replies = set(self.adapter.replies)
        now = time.monotonic()
        for name in self.adapter.replies:  # the follower timer starts with the first step
            self._last_reply.setdefault(name, now)
        if self.absent is not None:
            kept_off = self.absent(k)
            self._replies -= kept_off
            self._last_reply.update(dict.fromkeys(kept_off & set(self.adapter.replies), now))
        self.send([HilTick(k, RunState.RUNNING, self._own_run_id)])
        self._tick_time = self._last_tick_s = time.monotonic()

    def master_collect(self, timeout_s: float) -> bool:
        """Receive until every reply of this step is in (True) or `timeout_s` passed (False)."""
        if self.wire is not None:
            return self._collect_on_wire(timeout_s)
        deadline = time.monotonic() + timeout_s if timeout_s > 0.0 else None
        recv = self.bus.recv
        while self._replies:
            now = time.monotonic()
            remaining = 0.0 if deadline is None else deadline - now
            lost_at = self._follower_deadline()
            wait = remaining if lost_at is None else min(remaining, lost_at - now)
            msg = recv(max(0.0, wait))
            if msg is None and lost_at is not None and time.monotonic() >= lost_at:
                raise FollowerSilentError(self._silent_text())  # judged on an empty queue
            if msg is None:
                if remaining <= 0:
                    self.stats.reply_timeouts += 1
                    self._say(f"step {self.step_index}: no {', '.join(sorted(self._replies))}")
                    return False
                continue
            decoded = self._handle_at_master(msg)
            if decoded is not None and decoded.name != LOG_ACK:
                self._replies.discard(decoded.name)
                self._last_reply[decoded.name] = time.monotonic()
        return True

    def _collect_on_wire(self, timeout_s: float) -> bool:
        """`master_collect` on a wire model: until the port closes the step (replies late or
        lost on the wire are no follower's silence) or `timeout_s` passed (False)."""
        deadline, k = time.monotonic() + timeout_s, self.step_index
        while not self.wire.gate(k):
            if (lost_at := self._follower_deadline()) is not None and time.monotonic() >= lost_at:
                raise FollowerSilentError(self._silent_text())
            remaining = deadline - time.monotonic()
            msg = self.bus.recv(max(0.0, min(remaining, 0.05)))
            if msg is not None:
                self._handle_at_master(msg)
            elif remaining <= 0:
                self.stats.reply_timeouts += 1
                return False
        if self.wire.tap.complete(k):  # every follower's frames of the step came
            self._last_reply.update(dict.fromkeys(self._replies, time.monotonic()))
        self._replies = set()
        return True

    def _handle_at_master(self, msg: can.Message) -> Decoded | None:
        """`handle`, and the recorder's acknowledgement noted."""
        decoded = self.handle(msg)
        if decoded is not None and decoded.name == LOG_ACK:
            self._log_acked = max(self._log_acked, cast(HilLogAck, decoded.message).step_index)
        return decoded

    def _follower_deadline(self) -> float | None:
        """When the longest-silent awaited follower passes `follower_timeout_s`."""
        if self.follower_timeout_s is None or not self._replies:
            return None
        return min(self._last_reply[n] for n in self._replies) + self.follower_timeout_s

    def _silent_text(self) -> str:
        names = sorted(self._replies)
        who = sorted({self.protocol.spec(n).senders[0] for n in names})
        return (
            f"{self.adapter.role}: no {', '.join(names)} from {', '.join(who)} for "
            f"{self.follower_timeout_s:g} s (step {self.step_index}): "
            f"{' and '.join(who)} stopped answering"
        )

    def _await_log_ack(self, step: int, timeout_s: float) -> bool:
        """Receive until the recorder has acknowledged `step` (True) or `timeout_s` passed."""
        deadline = time.monotonic() + timeout_s
        recv = self.bus.recv
        while self._log_acked < step:
            remaining = deadline - time.monotonic()
            msg = recv(max(0.0, remaining))
            if msg is None:
                if remaining <= 0:
                    self.stats.reply_timeouts += 1
                    self._say(f"step {step}: no {LOG_ACK}")
                    return False
                continue
            self._handle_at_master(msg)
        return True

    def master_finish(self) -> None:
        if self.wait_log_ack:  # the last step logged before the end
            self._await_log_ack(self.step_index, self.reply_timeout_s)
        self.send([HilTick(self.step_index, RunState.FINISHED, self._own_run_id)])
        self._last_tick_s = time.monotonic()
        self.finished = True

    # -- whole runs -----------------------------------------------------------------------------
    def run(
        self,
        *,
        should_stop: Callable[[], bool] = lambda: False,
        idle_timeout_s: float = 30.0,
        max_steps: int | None = None,
    ) -> None:
        """Run until the scenario ends, `should_stop()` or (follower) no tick for `idle_timeout_s`
        after the first one. The wall and CPU time of the run go to the statistics."""
        is_master = self.is_master
        wall0, cpu0 = time.monotonic(), time.process_time()
        self.idle_timeout_s = idle_timeout_s
        try:
            if is_master and (
                missing := before_first_tick(self, wait_for_joins=self._bench_master)
            ):
                self._say(f"no join of {', '.join(sorted(r.node for r in missing))}: starting")
            if self.clock == Clock.LOCKSTEP and is_master:
                self._run_lockstep_master(should_stop, max_steps)
            elif self.clock == Clock.LOCKSTEP:
                self._run_lockstep_follower(should_stop)
            else:
                self._run_realtime(should_stop, is_master, max_steps)
        finally:
            end = time.monotonic()
            self.stats.run_s = end - wall0
            self.stats.cpu_s = time.process_time() - cpu0
            if self._last_tick_s is not None:
                self.stats.last_tick_to_exit_s = round(end - self._last_tick_s, 3)

    def _run_lockstep_master(self, should_stop: Callable[[], bool], max_steps: int | None) -> None:
        k = 0
        while (
            not self.adapter.finished(k)
            and not should_stop()
            and (max_steps is None or k < max_steps)
        ):
            self.master_begin(k)
            self.master_collect(self.reply_timeout_s)
            k += 1
        self.master_finish()

    def _run_lockstep_follower(self, should_stop: Callable[[], bool]) -> None:
        # The silence limit counts from the first tick: before it the plant may still be
        # starting (minutes under emulation); `should_stop` ends a node whose parent is gone.
        while not self.finished and not should_stop():
            self._challenge()
            if not self.poll(0.1):
                self._plant_alive()

    def _run_realtime(
        self, should_stop: Callable[[], bool], is_master: bool, max_steps: int | None
    ) -> None:
        self._t0 = time.monotonic()
        release = self._t0
        k = 0
        while not self.finished and not should_stop() and (max_steps is None or k < max_steps):
            if is_master and self.adapter.finished(k):
                break
            self._challenge()
            while (remaining := release - time.monotonic()) > 0:  # receive until the release
                msg = self.bus.recv(remaining)
                if msg is None and not is_master:  # judged once what is queued is read
                    self._plant_alive()
                if msg is not None:
                    tick_before = self._tick_time
                    self.handle(msg)
                    if not is_master and self._tick_time != tick_before:
                        release = self._phase_locked(release, self._tick_time)
            if self.finished:
                break
            self.stats.jitter_us.add((time.monotonic() - release) * 1e6)
            self.step_index = k
            self.do_step()
            if is_master:  # the tick marks the step in the log (followers keep their own clock)
                self.send([HilTick(k, RunState.RUNNING, self._own_run_id)])
                self._last_tick_s = time.monotonic()
            k += 1
            release += STEP_S
            late = time.monotonic() - release
            if late > 0:  # the step ended after the next release: a miss; skip releases now past
                skipped = int(late // STEP_S)
                self.stats.deadline_misses += 1 + skipped
                release += skipped * STEP_S
        if is_master:
            self.master_finish()

    def _plant_alive(self) -> None:
        """A follower that joined a run: `PlantSilentError` once no authentic tick came for its
        idle timeout (the end-of-run tick ends it before); called once what is queued is read."""
        last = self._last_tick_s
        if last is not None and time.monotonic() - last > self.idle_timeout_s:
            raise PlantSilentError(
                f"{self.adapter.role}: no authentic HIL_Tick for {self.idle_timeout_s:g} s after "
                f"step {self._tick_step}, and no end-of-run tick: the plant ended without one "
                "or is gone"
            )

    def _phase_locked(self, release: float, tick_s: float) -> float:
        """A realtime follower's next release moved toward the plant's tick plus its offset
        (`Adapter.phase_offset_s`), at most `PHASE_SLEW_S` per tick: the node keeps its own
        10 ms task (no tick: its own clock), but at a fixed place in the plant's cycle, so it
        always steps on the plant's frames (and the TCU on the ECU's) of the same step."""
        target = tick_s + self.adapter.phase_offset_s
        error = (release - target + STEP_S / 2) % STEP_S - STEP_S / 2
        return release - max(-PHASE_SLEW_S, min(PHASE_SLEW_S, error))

    def summary(self) -> dict[str, Any]:
        """The node's statistics (`NodeStats.summary`) with the bus's receive errors."""
        filtered = getattr(self.bus, "filtered", 0)  # an in-process bus's acceptance filter
        summary = self.stats.summary(self.receiver, self.bus.summary(), filtered)
        join = {"join": self.join.summary()} if self.join is not None else {}
        return {**summary, "intruders": self.intruders.summary(), "run_id": self.run_id, **join}

    def write_stats(self, path: str | os.PathLike[str]) -> dict[str, Any]:
        summary = self.summary()
        Path(path).write_text(json.dumps(summary, indent=2) + "\n")
        return summary
