"""`hil sim`: the three nodes stepped in lockstep order in this process on a copy-free
in-process bus (`hil.transport.local`), frames carrying the simulated time; the reference run
that a lockstep run of processes (`hil.run.processes`) equals frame by frame."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import can

from firmware_sim.timebase import STEP_S
from hil.faults.hooks import FaultRecord, HookedBus
from hil.faults.plan import FaultPlan
from hil.faults.plant import check_plant_faults
from hil.faults.process import SimFaults
from hil.faults.record import write_specs
from hil.faults.spec import FaultSpec
from hil.node.adapters import build_adapter
from hil.node.clock import Clock
from hil.node.runtime import RUN_ID_BITS, Node
from hil.protocol import Protocol
from hil.protocol.messages import HilLogAck
from hil.protocol.roles import Role
from hil.run.keys import RunAuth, run_auth
from hil.run.logfile import Recorder
from hil.run.recorder import Acknowledger
from hil.run.result import ROLES_START_ORDER, RunResult, closing_bus, record_provenance
from hil.run.verdicts import judging
from hil.run.wire import WirePort, WireTap, ack_time, refuse_on_wire, tap_for
from hil.runfolder.layout import write_scenario
from hil.scenario.load import Scenario
from hil.transport.filters import id_filters
from hil.transport.local import LocalChannel
from hil.transport.spec import BusSpec
from hil.transport.wakeup import listened_ids

__all__ = ["simulate"]


class _SimClock:
    """Simulated send times: step k's j-th frame at k * STEP_S + j * 10 us (order kept); set
    `step` when a step begins."""

    def __init__(self) -> None:
        self.step = 0

    @property
    def step(self) -> int:
        return self._step

    @step.setter
    def step(self, k: int) -> None:
        self._step, self._base, self._j = k, k * STEP_S, 0

    def __call__(self) -> float:
        t = self._base + self._j * 1e-5
        self._j += 1
        return t


def simulate(
    scenario: Scenario,
    run_dir: Path,
    *,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    hooks: dict[str, Callable[[can.Message], can.Message | None]] | None = None,
    run_id: int | None = None,
    auth: RunAuth | None = None,
    faults: Sequence[FaultSpec] = (),
) -> RunResult:
    """The three nodes stepped in order in this process on a private in-process bus.

    Order per step: the plant sends its frames and the tick, the ECU steps, the TCU steps (it
    has the ECU's frame of this step), the plant collects the replies, the recorder logs the
    step and sends its ``HIL_LogAck`` - exactly the lockstep order of the multi-process run. Frames carry the simulated time. `hooks` maps a role (ecu,
    tcu, plant) to a function that may replace or drop (None) each frame on its way to that
    node: fault injection for tests. Frames are shared between the receivers: a hook returns
    a new message instead of altering the one it is given. `run_id` is HIL_Tick's; by default
    the seed's low 16 bits, so that a sim is reproduced frame by frame from its seed; a lockstep
    run given the same seed and run id sends the same frames. `auth`: SecOC (default: a fresh
    master key and epoch; `hil.run.keys`); the verdicts go to ``bus.auth`` (`hil.analysis.auth_verdicts`).
    `faults` (after the scenario's ``[[faults]]``) act as in a process run (`hil.faults`);
    every run writes ``faults.jsonl``. With ``run.wire`` every frame crosses a CAN wire model
    (`hil.run.wire`), whose figures go to ``wire.json``.
    """
    auth = run_auth() if auth is None else auth
    seed = scenario.run.seed if seed is None else seed
    run_id = seed % (1 << RUN_ID_BITS) if run_id is None else run_id
    protocol = Protocol.shared()  # the DBC compiled once per process, this run's own copy
    protocol.frame_memo = {}  # one bus object per frame for every receiver: decoded once
    plan = FaultPlan((*scenario.faults, *faults), seed, protocol)
    check_plant_faults(plan.specs, scenario.plant_params())
    if scenario.run.wire_bitrate is not None:
        refuse_on_wire(plan)
    clock = _SimClock()
    channel = LocalChannel(clock=clock)
    adapters = {role: build_adapter(role, scenario, seed) for role in ROLES_START_ORDER}
    (run_dir / "nodes").mkdir(parents=True, exist_ok=True)
    write_scenario(run_dir, scenario, seed)
    write_specs(run_dir, plan.specs)
    with ExitStack() as stack:
        local = BusSpec("hil_local", reason="in-process, copy-free")
        stack.enter_context(
            record_provenance(run_dir, "sim", Clock.LOCKSTEP, local, auth, protocol)
        )
        buses, taps = _sim_buses(stack, channel, protocol, (scenario, plan, auth), hooks)
        wire_ports = dict(buses) if taps else {}
        hooked = FaultRecord(protocol, clock)
        for role, hook in (hooks or {}).items():
            buses[role] = HookedBus(buses[role], hook, hooked.noter(role))
        sim = SimFaults(plan, lambda: channel.bus(copy_on_send=False), taps)
        memo: dict = {}  # the nodes' MAC memo: a receiver's verify reuses the sender's CMAC

        def make(adapter: Any, bus: Any, name: str) -> Node:  # a restarted one too: its role's keys
            config = auth.config(adapter.role.lower(), protocol, memo)
            return _sim_node(stack, adapter, bus, protocol, run_dir, run_id, name, config)

        fresh = lambda role: build_adapter(role, scenario, seed)  # noqa: E731
        nodes, followers, extra, buses = sim.nodes(stack, adapters, buses, make, fresh)
        for role, node in nodes.items():
            node.wire = wire_ports.get(role)
        recorder = stack.enter_context(Recorder(run_dir / "bus.log", flush_each_frame=False))
        record, write_verdicts = judging(recorder.on_message_received, protocol, auth, memo)
        recorder_auth = auth.config(None, protocol, memo)
        acknowledge = _acknowledger(buses["recorder"], protocol, recorder_auth, record, bool(taps))
        start = time.perf_counter()
        drain = (buses["recorder"].recv, record, acknowledge)
        k = _step_all(clock, nodes["plant"], followers, drain, progress)
        wall = time.perf_counter() - start
    if write_verdicts is not None:
        write_verdicts(run_dir)
    if taps:
        taps["recorder"].write(run_dir, k * STEP_S)
    sim.write(run_dir, hooked.records)
    stats = {r: n.write_stats(run_dir / "nodes" / f"{r}.json") for r, n in nodes.items()}
    for node in extra:
        node.write_stats(run_dir / "nodes" / f"{node.adapter.role.lower()}.2.json")
    return RunResult(run_dir, k, recorder.frames, wall, stats)


def _acknowledger(
    bus: Any,
    protocol: Protocol,
    auth: Any,
    record: Callable[[can.Message], None],
    wired: bool,
) -> Callable[[int], None]:
    """The recorder's ``HIL_LogAck`` of a step, as a lockstep run's: sent and logged (on a wire
    model at the step's end, `hil.run.wire.ack_time`); `auth`: the recorder's keys."""
    acks = Acknowledger(protocol, auth)

    def acknowledge(step: int) -> None:
        for frame in acks.frames(step):
            bus.send(frame)
            if wired:
                frame.timestamp = ack_time(step)
            record(frame)

    return acknowledge


def _sim_buses(
    stack: ExitStack,
    channel: LocalChannel,
    protocol: Protocol,
    run: tuple[Scenario, FaultPlan, RunAuth],
    hooks: dict[str, Any] | None,
) -> tuple[dict[str, Any], dict[str, WireTap]]:
    """The private bus of each node and the recorder, a node's filtered to what it takes; on
    the scenario's wire model a port to its own copy of the wire instead (`hil.run.wire`, which
    takes every frame)."""
    scenario, plan, auth = run
    buses: dict[str, Any] = {}
    taps: dict[str, WireTap] = {}
    for role in (Role.PLANT, Role.ECU, Role.TCU, "recorder"):
        # a node sends a new message per frame and never touches it again: no copies at all
        bus: Any = stack.enter_context(closing_bus(channel.bus(copy_on_send=False)))
        tap = tap_for(role, scenario, plan, authenticated=auth.on, wait_s=0.0)
        if tap is not None:
            taps[role] = tap
            bus = WirePort(bus, tap)
        elif role != "recorder" and role not in (hooks or {}):  # a hooked node sees every frame
            # the plant of hil sim waits for no acknowledgement: the recorder's are not its
            acks = {protocol.spec(n).frame_id for n in protocol.with_crypto(HilLogAck.NAME)}
            ids = listened_ids(protocol, role) - (acks if role == Role.PLANT else set())
            bus.set_filters(id_filters(ids))
        buses[role] = bus
    return buses, taps


def _step_all(
    clock: _SimClock,
    plant: Node,
    followers: list[Node],
    drain: tuple[
        Callable[[float], can.Message | None], Callable[[can.Message], None], Callable[[int], None]
    ],
    progress: Callable[[int, int], None] | None,
) -> int:
    """Step the nodes of `simulate` in lockstep order to the end; the steps taken. `drain`:
    the recorder's receive, its log and its acknowledgement of a step."""
    recv, record, acknowledge = drain
    total = plant.adapter.n_steps  # type: ignore[attr-defined]
    k = 0
    while not plant.adapter.finished(k):
        clock.step = k
        plant.master_begin(k)
        for node in followers:
            node.poll(0.0, force=True)
        plant.master_collect(0.0)
        while (msg := recv(0.0)) is not None:
            record(msg)
        acknowledge(k)
        if progress:
            progress(k, total)
        k += 1
    clock.step = k
    plant.master_finish()
    for node in followers:
        node.poll(0.0)
    while (msg := recv(0.0)) is not None:
        record(msg)
    return k


def _sim_node(
    stack: ExitStack,
    adapter: Any,
    bus: Any,
    protocol: Protocol,
    run_dir: Path,
    run_id: int,
    name: str,
    auth: Any,
) -> Node:
    """One lockstep node of `simulate`, its console in ``nodes/<name>.txt``."""
    console = stack.enter_context(open(run_dir / "nodes" / f"{name}.txt", "w"))  # noqa: SIM115
    return Node(adapter, bus, protocol, clock=Clock.LOCKSTEP, log=console, run_id=run_id, auth=auth)
