"""`hil gateway`: forwards every frame between two python-can buses, a bench (a real TCU) and
the emulated vehicle (``hil node ecu`` and ``hil node plant``, or a whole rig), applying the
faults a wire between them can have, so a real TCU is tested under the same faults as the
emulated one.

Vehicle -> bench (the TCU's inputs): ``drop`` and ``delay`` with target tcu (or no target),
``blackout`` and ``corrupt_crc`` of a message (on the wire: the frame is not forwarded, or
forwarded with a wrong CRC byte: E2E rejects it, the MAC does not cover that byte; a
collection's crypto PDU goes where its message went),
and the attacks ``spoof``, ``replay``, ``flood``, ``error_frames`` (sent to the bench: no key).
Bench -> vehicle (the TCU's commands): ``drop``/``delay`` with target ecu or plant (one bus:
every receiver on the vehicle side loses the frame), ``blackout``, ``corrupt_crc``. Faults of
a sender's stack (``freeze_counter``, ``stuck_signal``), of the plant and of processes have no
place on a wire: refused. Time is wall time from the first HIL_Tick the gateway forwards (the
start of the run); the fault record is written to ``faults.jsonl``.

With a wire model (``--wire can500k``, `GatewayWire`) both directions share one CAN wire in
wall time: a frame is forwarded once its bits have crossed it (`hil.transport.can_wire.Wire`:
each side's frames in their order, the lowest id first between the sides, from when it came),
and the wire's figures go to ``wire.json``.
"""

from __future__ import annotations

import json
import random
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from hil.faults.attack import Attackers
from hil.faults.delivery import FaultPort, PortClock, clock_messages
from hil.faults.plan import FaultPlan
from hil.faults.record import FILE, FaultLog, write_events
from hil.faults.spec import FaultError, FaultSpec
from hil.node.foreign import OwnFrames, bus_echoes
from hil.protocol.timebase import TICK
from hil.transport.can_wire import Offer, Wire

TX_QUEUE_FRAMES = 16
"""Each side's transmit queue on the gateway's wire (as `hil.run.wire`): a flood loses frames."""

ON_A_WIRE = ("drop", "delay", "blackout", "corrupt_crc", "spoof", "replay", "flood", "error_frames")
POLL_S = 0.05


def check_gateway_faults(specs: list[FaultSpec]) -> None:
    for s in specs:
        if s.kind not in ON_A_WIRE:
            raise FaultError(
                f"hil gateway: {s.text}: a {s.kind} fault has no place on a wire between two "
                f"buses (the gateway applies {', '.join(ON_A_WIRE)}); run it in the node "
                "(hil node ... --fault)"
            )


class _Side(FaultPort):
    """One direction's receiving port: its delivery faults, the wire faults, echoes dropped."""

    def __init__(
        self,
        bus: can.BusABC,
        roles: tuple[str, ...],
        plan: FaultPlan,
        clock: PortClock,
        log: FaultLog,
    ) -> None:
        super().__init__(bus, roles[0], plan, clock, log, name=f"gateway {'/'.join(roles)}")
        proto = plan.protocol
        names = {n for r in roles for n in proto.received_by(r.upper())} - clock_messages(proto)
        self._inputs = {proto.spec(n).frame_id: n for n in names}
        self._faults = [
            (s, random.Random(s.seed_for(plan.run_seed)))
            for r in roles
            for s in plan.delivery_for(r)
        ]
        self._wire = [
            (s, random.Random(s.seed_for(plan.run_seed)))
            for s in plan.of(("blackout", "corrupt_crc"))
            if s.message in names
        ]
        self._own_ids = frozenset()
        self.own = OwnFrames() if bus_echoes(bus) else None
        """The frames forwarded onto this bus, to be dropped as their echoes (None: the bus
        echoes none, `hil.node.foreign.bus_echoes`; a copy of one is then another node's frame)."""
        self.down = None

    def _deliver(self, msg: can.Message) -> can.Message | None:
        if self.own is not None and self.own.is_echo(msg):
            return None  # a frame this gateway forwarded onto this bus
        name = self._inputs.get(msg.arbitration_id)
        t = self.port_clock.time_of(msg)
        linked = self._linked.get(name) if name is not None else None  # a crypto PDU's message
        if linked is not None and self._fate.get(linked, ("",))[0] == "blackout":
            del self._fate[linked]
            return None  # its message was not forwarded: nor is it (the same event)
        for spec, rng in self._wire:
            if name is None or name != spec.message or not spec.active(t):
                continue
            step = self.port_clock.step_of(msg)
            if spec.kind == "blackout":
                self.fault_log.add(spec, step, t, msg, gap=name)
                self._fate[name] = ("blackout", spec)
                return None
            if spec.rate is None or rng.random() < spec.rate:
                data = bytearray(msg.data)
                data[0] ^= 0xFF
                self.fault_log.add(spec, step, t, msg, gap=name)
                msg = can.Message(
                    arbitration_id=msg.arbitration_id,
                    data=data,
                    is_extended_id=False,
                    timestamp=msg.timestamp,
                )
        return super()._deliver(msg)


class GatewayWire:
    """One CAN wire in wall time between the gateway's two sides: `put` a frame as it comes,
    a thread sends it on when the wire has carried it."""

    TICK_S = 0.0002

    def __init__(self, bitrate: int, label: str) -> None:
        self.wire = Wire(bitrate, tx_queue_frames=TX_QUEUE_FRAMES)
        self.errors: list[str] = []
        self.label = label
        self._lock = threading.Lock()
        self._t0 = time.monotonic()

    def put(self, frame: can.Message, side: str, out: Callable[[can.Message], None]) -> None:
        name = f"0x{frame.arbitration_id:03X}"
        with self._lock:
            self.wire.offer(
                Offer(time.monotonic() - self._t0, frame.arbitration_id, bytes(frame.data),
                      name, frame.is_extended_id, side, frame.is_error_frame, (frame, out))
            )  # fmt: skip

    def pump(self, stop: threading.Event) -> None:
        """Send each frame on when its last bit has crossed (until `stop`, then the rest)."""
        due: deque[tuple[float, Offer]] = deque()
        while True:
            stopping = stop.is_set()
            now = time.monotonic() - self._t0
            with self._lock:
                due.extend(self.wire.drain() if stopping else self.wire.advance(now))
            while due and (due[0][0] <= now or stopping):
                frame, out = due.popleft()[1].item
                try:
                    out(frame)
                except (can.CanError, OSError) as exc:  # counted; the wire goes on
                    self.errors.append(f"{type(exc).__name__}: {exc}")
            if stopping:
                return
            time.sleep(self.TICK_S)

    def summary(self) -> dict[str, Any]:
        figures = self.wire.stats.figures(self.label, max(time.monotonic() - self._t0, 1e-9))
        return {**figures, "send_errors": self.errors[-5:]}


class Gateway:
    """Forwards between `vehicle` and `bench` (open python-can buses) with `plan`'s faults,
    through `wire` if given."""

    def __init__(
        self,
        vehicle: can.BusABC,
        bench: can.BusABC,
        plan: FaultPlan,
        wire: GatewayWire | None = None,
    ) -> None:
        check_gateway_faults(list(plan.specs))
        self.plan = plan
        self.wire = wire
        self._t0: float | None = None
        wall = lambda: -1.0 if self._t0 is None else time.monotonic() - self._t0  # noqa: E731
        self.logs = (FaultLog("tcu"), FaultLog("wire"))
        self._to_bench = _Side(
            vehicle, ("tcu",), plan, PortClock(plan.protocol, wall=wall), self.logs[0]
        )
        self._to_bench.attacks = Attackers.of(plan, self.logs[1])
        self._to_vehicle = _Side(
            bench, ("ecu", "plant"), plan, PortClock(plan.protocol, wall=wall), self.logs[0]
        )
        self._tick_id = plan.protocol.spec(TICK).frame_id
        self.forwarded = [0, 0]
        self._stop = threading.Event()
        self.errors: list[str] = []

    def _pump(self, side: _Side, out: can.BusABC, other: _Side, index: int) -> None:
        while not self._stop.is_set():
            try:
                msg = side.recv(POLL_S)
                if msg is None:
                    continue
                if (
                    self._t0 is None
                    and msg.arbitration_id == self._tick_id
                    and not msg.is_error_frame
                ):
                    self._t0 = time.monotonic()
                frame = can.Message(
                    arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=msg.is_extended_id,
                    is_error_frame=msg.is_error_frame, is_remote_frame=msg.is_remote_frame, dlc=msg.dlc,
                )  # fmt: skip
                if self.wire is not None:
                    self.wire.put(frame, "bench" if index else "vehicle", self._sender(out, other))
                else:
                    self._sender(out, other)(frame)
                self.forwarded[index] += 1
            except (can.CanError, OSError) as exc:
                self.errors.append(f"{type(exc).__name__}: {exc}")
                time.sleep(POLL_S)

    @staticmethod
    def _sender(out: can.BusABC, other: _Side) -> Callable[[can.Message], None]:
        def send(frame: can.Message) -> None:
            if other.own is not None:
                other.own.sent(frame)
            out.send(frame)

        return send

    def run(self, duration_s: float | None = None) -> None:
        """Forward until `stop` (or Ctrl-C), at most `duration_s` seconds."""
        threads = [
            threading.Thread(target=self._pump, args=(self._to_bench, self._to_vehicle.bus, self._to_vehicle, 0), daemon=True),
            threading.Thread(target=self._pump, args=(self._to_vehicle, self._to_bench.bus, self._to_bench, 1), daemon=True),
        ]  # fmt: skip
        if self.wire is not None:
            threads.append(threading.Thread(target=self.wire.pump, args=(self._stop,), daemon=True))
        for t in threads:
            t.start()
        try:
            deadline = None if duration_s is None else time.monotonic() + duration_s
            while not self._stop.is_set() and (deadline is None or time.monotonic() < deadline):
                time.sleep(POLL_S)
        finally:
            self._stop.set()
            for t in threads:
                t.join(2.0)

    def stop(self) -> None:
        self._stop.set()

    def write(self, folder: Path) -> Path:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / FILE
        write_events(path, [log.events for log in self.logs])
        if self.wire is not None:
            (folder / "wire.json").write_text(json.dumps(self.wire.summary(), indent=1) + "\n")
        return path

    def summary(self) -> dict[str, Any]:
        return {
            "to_bench": self.forwarded[0],
            "to_vehicle": self.forwarded[1],
            "events": sum(len(log.events) for log in self.logs),
            "errors": self.errors[-5:],
            **({"wire_bus_load_pct": self.wire.summary()["bus_load_pct"]} if self.wire else {}),
        }
