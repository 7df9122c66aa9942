"""The recorder of `hil run`: every frame of the run in the log, also on a loaded host.

Two threads: the receive thread reads the bus (never blocked by the file) and hands each frame
to the writer thread through a queue; the writer writes the log, taking what is queued in
batches (`WRITER_BATCH_S`) and flushing the file after each. In lockstep the receive thread
also knows, from the DBC (`hil.analysis.audit.StepSchedule`), which frames each step holds; once it
has all of step k it sends ``HIL_LogAck(k)`` (node LOGGER), which the plant waits for before
it sends the tick of step k+1 (`hil.node.runtime.Node.master_begin`): the rig cannot run ahead of its log. In realtime nothing can
hold the rig; losses are counted from the log afterwards (`hil.analysis.audit.LogAudit`).

Lockstep logs hold the frames in the order they came (what a logger beside the run sees,
frame for frame, the recorder's own acknowledgements included) at the simulated time of their
step, as `hil sim` writes them: step k's j-th frame at k * 10 ms + j * 10 us (a plant frame's
step is the tick's after it, so it waits for that tick; a late reply of the previous step keeps
its step's time); on a CAN wire model
(`hil.run.wire`) the frames the wire delivered, at their delivery times. Realtime logs keep the
receive time. The recorder logs its own acknowledgements as it sends them (they are on the bus;
the log audit knows them as the recorder's), any other frame of their ids (a forged one) as it
comes, and every tick that is no authentic tick of the run (`TickGate`).
"""

from __future__ import annotations

import copy
import os
import queue
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can

from firmware_sim.timebase import STEP_S
from hil.analysis.audit import StepSchedule, StepTracker
from hil.node.bus import NodeBus
from hil.node.foreign import OwnFrames, bus_echoes
from hil.protocol import Protocol, Sender
from hil.protocol.messages import HilLogAck
from hil.protocol.secoc import RECORDER_NODE, AuthConfig, Session
from hil.protocol.values import RunState
from hil.run.logfile import Recorder
from hil.run.tick_gate import TickGate
from hil.run.wire import WireTap, ack_time
from hil.transport.guard import BusBrokenError

FRAME_SPACING_S = 1e-5
"""Simulated time between two frames of one step in a lockstep log (as `hil sim`)."""
RECEIVE_POLL_S = 0.05
ERROR_BACKOFF_S = 0.01
WRITER_BATCH_S = 0.02
"""The writer thread takes what is queued at most this often: few wake-ups, few GIL hand-overs
to the receive thread, which acknowledges the steps."""
SWITCH_INTERVAL_S = 0.0005
"""The interpreter's thread switch interval while a recorder runs: a frame that arrives while
the writer holds the GIL waits at most this long for the receive thread (Python's default is
5 ms, which delayed each HIL_LogAck and with it the plant). The writer is not niced: a thread
holding the GIL at a low priority would hold up the receive thread with it."""


class Acknowledger:
    """The recorder's ``HIL_LogAck`` of a step, signed with its own key (node LOGGER)."""

    def __init__(self, protocol: Protocol, auth: AuthConfig | None) -> None:
        self._session: Session | None = None
        if auth is not None:  # (in hil sim with the nodes' MAC memo: `AuthConfig.memo`)
            own = {RECORDER_NODE: auth.keys[RECORDER_NODE]}
            self._session = AuthConfig(own, auth.epoch, auth.memo).session()
        self._sender = Sender(protocol, self._session)

    def frames(self, step: int) -> tuple[can.Message, ...]:
        """The acknowledgement of `step` and its crypto PDU (freshness: step * 4)."""
        if self._session is not None:
            self._session.step = step
        return self._sender.frames(HilLogAck(step))


class RunRecorder:
    """Records `bus` into `path` (any python-can log format) with a receive and a writer thread."""

    def __init__(
        self,
        bus: NodeBus,
        path: str | os.PathLike[str],
        protocol: Protocol,
        *,
        lockstep: bool,
        channel_label: str = "can0",
        auth: AuthConfig | None = None,
        absent: Callable[[int], frozenset[str]] | None = None,
        wire: WireTap | None = None,
    ) -> None:
        """`auth`: the run's keys and epoch (None: ``--no-auth``): the recorder signs its
        HIL_LogAck with its own key and takes a tick only with the plant's MAC (`TickGate`).
        `absent`: the messages a fault keeps off the wire at a step (`hil.faults`): a step is
        complete without them. `wire`: the recorder's copy of the run's CAN wire model
        (`hil.run.wire`): the log holds what it delivers, when it delivers it (the steps are
        still acknowledged as the frames come)."""
        self.bus = bus
        self.wire = wire
        self.path = Path(path)
        self.lockstep = lockstep
        self.schedule = StepSchedule(protocol, authenticated=auth is not None)
        self.gate = TickGate(protocol, auth)
        self._tick_auth_id = self.gate.auth_id
        self._final_tick = False
        self.absent = absent
        self.tracker = StepTracker(self.schedule)
        self._acks = Acknowledger(protocol, auth)
        self._ack_ids = frozenset(
            protocol.spec(n).frame_id for n in protocol.with_crypto(HilLogAck.NAME)
        )
        self._own = OwnFrames() if bus_echoes(bus) else None
        self._echo_steps: dict[tuple[int, bytes], int] = {}
        """The acknowledgements sent whose echo has not come, and their steps."""
        self._echoed = getattr(bus, "echoes_own_frames", None) is True
        """The bus says it gives the recorder's frames back (udp_multicast and SocketCAN opened
        with ``receive_own_messages``): an acknowledgement is logged where it comes back, else
        where it was sent."""
        self.foreign_acks = 0
        """Frames of the recorder's own ids it did not send (logged; bus.auth judges them)."""
        self._log = Recorder(self.path, channel_label, flush_each_frame=False)
        self._queue: queue.SimpleQueue[tuple[int, can.Message] | None] = queue.SimpleQueue()
        self._order: deque[list[Any]] = deque()
        """Lockstep: the frames in the order they came, each [message, step], written once its
        step is known (a plant frame's comes with its tick): the log is what a logger beside
        the run sees, frame for frame, the recorder's own acknowledgements included."""
        self._held: dict[int, set[str]] = {}
        self._stop = threading.Event()
        self.finished = threading.Event()
        """Set once the plant's last tick (RunState 1) is recorded."""
        self.step = -1
        """The newest step of the plant's ticks."""
        self.first_tick_at: float | None = None
        """When the plant's first (authentic) tick came (monotonic): the loop's start."""
        self.acks_sent = 0
        self.errors: Counter[str] = Counter()
        """Receive and send errors by kind (the recording goes on)."""
        self.broken: BusBrokenError | None = None
        """Set when the bus kept failing past its timeout (`hil.transport.guard`): the recording ended."""
        self._threads = [
            threading.Thread(
                target=self._timed, args=(self._receive,), name="receive", daemon=True
            ),
            threading.Thread(target=self._timed, args=(self._write,), name="write", daemon=True),
        ]
        self.cpu_s: dict[str, float] = {}
        """CPU time of each thread (receive, write), once it has ended."""
        self._started = False
        self._switch_interval: float | None = None

    def start(self) -> RunRecorder:
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
        for thread in self._threads:
            thread.start()
        self._started = True
        return self

    def stop(self) -> None:
        """Stop receiving, write what is queued and close the log."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._started:
            self._threads[0].join(5.0)
            for msg in self.gate.flush():  # ticks without their crypto PDU (a cut run)
                self._plain(msg)
            for placed in self.tracker.flush():  # plant frames after the last tick (a cut run)
                placed.item[1] = placed.step
            for entry in self._order:  # (a cut run) whatever has no step: the last one's
                if entry[1] is None:
                    entry[1] = max(self.tracker.last_tick, 0)
            self._flush_order()
            for msg in self.wire.finish() if self.wire is not None else ():
                self._queue.put((-1, msg))
            self._queue.put(None)
            self._threads[1].join(30.0)
        self._log.stop()
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)

    def __enter__(self) -> RunRecorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _timed(self, body: Callable[[], None]) -> None:
        start = time.thread_time()
        try:
            body()
        finally:
            self.cpu_s[threading.current_thread().name] = round(time.thread_time() - start, 6)

    # -- receive thread -------------------------------------------------------------------------
    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(RECEIVE_POLL_S)
            except BusBrokenError as exc:  # reopened with back-off already: the run must fail
                self.broken = exc
                return
            except (can.CanError, OSError, ValueError) as exc:
                self.errors[type(exc).__name__] += 1
                time.sleep(ERROR_BACKOFF_S)
                continue
            if msg is None:
                continue
            if msg.arbitration_id in self._ack_ids and not msg.is_extended_id:
                if self._own is not None and self._own.is_echo(msg):
                    self._log_echo(msg)  # its own acknowledgement: logged where it is on the bus
                    continue
                self.foreign_acks += 1  # another's: logged like any frame, never an ack
            if self.wire is not None:
                for delivered in self.wire.received(msg):
                    self._queue.put((-1, delivered))
            self._on_frame(msg)

    def _entry(self, msg: can.Message, step: int | None = None) -> list[Any]:
        """The frame's place in the log, in the order of arrival (its step filled in later)."""
        entry = [msg, step]
        if self.wire is None:
            self._order.append(entry)
        return entry

    def _flush_order(self) -> None:
        order = self._order
        while order and order[0][1] is not None:
            msg, step = order.popleft()
            self._queue.put((step, msg))

    def _plain(self, msg: can.Message) -> None:
        """A frame that is no step's tick (a forged one, an error frame): at the last step."""
        self._entry(msg, max(self.tracker.last_tick, 0))
        self._flush_order()

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            self._plain(msg)
            return
        for gated in self.gate.feed(msg):
            if gated.msg.arbitration_id == self.gate.tick_id and not gated.tick:
                self._plain(gated.msg)
            else:
                self._place(gated.msg)
        self._flush_order()

    def _place(self, msg: can.Message) -> None:
        entry = self._entry(msg)
        for placed in self.tracker.feed(msg.arbitration_id, bytes(msg.data), entry):
            placed.item[1] = placed.step
            if placed.tick is not None:
                if placed.tick.run_state is RunState.FINISHED:
                    self._final_tick = True
                    if self._tick_auth_id is None:
                        self.finished.set()
                else:
                    self.step = placed.tick.step_index
                    if self.first_tick_at is None:
                        self.first_tick_at = time.monotonic()
            if self.lockstep and placed.name in self.schedule.period_steps:
                self._hold(placed.step, placed.name)
        if self._final_tick and msg.arbitration_id == self._tick_auth_id:
            self.finished.set()  # the last tick's crypto PDU: the last frame of the run

    def _hold(self, step: int, name: str) -> None:
        held = self._held.setdefault(step, set())
        held.add(name)
        expected = self.schedule.expected(step)
        if self.absent is not None:
            expected = expected - self.absent(step)
        if held >= expected:
            del self._held[step]
            for old in [k for k in self._held if k < step - 1]:
                del self._held[old]  # a step that never completed: the log audit reports it
            try:
                for frame in self._acks.frames(step):
                    if self._own is not None:
                        self._own.sent(frame)
                    self.bus.send(frame)
                    self._log_own(frame, step)
                self.acks_sent += 1
            except (can.CanError, OSError) as exc:
                self.errors[f"ack {type(exc).__name__}"] += 1

    def _log_own(self, frame: can.Message, step: int) -> None:
        """An acknowledgement the recorder sent: on the bus, so in the log: where the bus gives
        it back among the others (`_log_echo`), else where it was sent; on a wire model at the
        end of its step (`hil.run.wire`)."""
        if self.wire is not None:
            frame = copy.copy(frame)
            frame.timestamp = ack_time(step)
            self._queue.put((-1, frame))
        elif self._echoed:
            self._echo_steps[(frame.arbitration_id, bytes(frame.data))] = step
        else:
            self._entry(frame, step)
            self._flush_order()

    def _log_echo(self, msg: can.Message) -> None:
        step = self._echo_steps.pop((msg.arbitration_id, bytes(msg.data)), None)
        if step is not None and self.wire is None:
            self._entry(msg, step)
            self._flush_order()

    # -- writer thread --------------------------------------------------------------------------
    def _batches(self) -> Iterator[list[tuple[int, can.Message]]]:
        """What is queued, at most every `WRITER_BATCH_S`, until the end of the queue."""
        get, get_nowait, empty = self._queue.get, self._queue.get_nowait, self._queue.empty
        while True:
            batch = []
            item = get()
            while item is not None:
                batch.append(item)
                if empty():
                    break
                item = get_nowait()
            if batch:
                yield batch
            if item is None:
                return
            time.sleep(WRITER_BATCH_S)  # the GIL and the CPU to the receive thread meanwhile

    def _write(self) -> None:
        spacing: dict[int, int] = {}  # frames written per step (a lockstep log's time in it)
        for batch in self._batches():
            for step, msg in batch:
                if not self.lockstep or self.wire is not None:
                    self._log.on_message_received(msg)
                    continue
                j = spacing.get(step, 0)
                spacing[step] = j + 1
                if len(spacing) > 64:
                    for old in [k for k in spacing if k < step - 32]:
                        del spacing[old]
                msg = copy.copy(msg)
                msg.timestamp = step * STEP_S + j * FRAME_SPACING_S
                msg.channel = None  # the writer's label (`Recorder`), on this copy already
                self._log.on_message_received(msg)
            self._log.flush()

    @property
    def frames(self) -> int:
        """Frames written to the log so far."""
        return self._log.frames
