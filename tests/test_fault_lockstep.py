"""Faults across processes: a lockstep `hil run` with faults of every deterministic kind gives
the fault record, the frames and the reactions of `hil sim`; `hil gateway` forwards between two
buses applying faults on the wire."""

from __future__ import annotations

import json
import os
import random
import threading
import time

import can
import pytest

from hil.analysis.report import load_trace, trace_differences
from hil.faults import parse_fault
from hil.faults.gateway import Gateway
from hil.faults.plan import FaultPlan
from hil.protocol.messages import HilTick, PlantDriveline, PlantVehicle, TcuClutchCmd
from hil.protocol.secoc import AuthConfig, derive_keys
from hil.protocol.values import RunState
from hil.run.keys import RunAuth
from hil.run.processes import run_processes
from hil.run.sim import simulate
from hil.scenario.load import load_scenario
from hil.transport.ports import port_range
from hil.transport.spec import open_bus, resolve_bus

pytestmark = pytest.mark.slow

FAULTS = [
    "drop:target=tcu,rate=0.1,start_s=1.6,duration_s=0.2",
    "blackout:message=ECU_EngineStatus,start_s=1.85,duration_s=0.1",
    "corrupt_crc:message=PLANT_Driveline,rate=0.5,start_s=2.0,duration_s=0.05",
    "freeze_counter:message=DRIVER_Input,start_s=2.1,duration_s=0.05",
    "stuck_signal:signal=TCU_ClutchCmd.ThrowoutPosCmd,value=5.0,start_s=2.2,duration_s=0.03",
    "sensor:sensor=clutch_speed,mode=offset,value=3.0,start_s=2.25,duration_s=0.05",
    "delay:target=plant,message=TCU_ClutchCmd,delay_s=0.02,start_s=2.35,duration_s=0.05",
    "flood:id=0x050,rate_hz=1000,start_s=2.45,duration_s=0.03",
    'spoof:message=TCU_ClutchCmd,signals="TcuState=1;ThrowoutPosCmd=10",rate_hz=1000,'
    "start_s=1.75,duration_s=0.03",  # no key: rejected (mac), the real frame still awaited
    "error_frames:rate_hz=200,start_s=2.45,duration_s=0.03",
    "actuator:mode=slow,value=4.0,start_s=2.5,duration_s=0.05",
    "restart:node=tcu,start_s=2.6,duration_s=0.05",
    "kill:node=ecu,start_s=2.7",
    "kiss_shift:delta_mm=-0.4,start_s=1.65",
]
SHORT = ["run.duration_s=2.8"]
TEST_AUTH = RunAuth(derive_keys(bytes(range(16))), 0x5EC0C, "test key")


def test_lockstep_with_faults_equals_hil_sim(protocol, udp_spec, tmp_path) -> None:
    """With SecOC on: one test key and epoch for both runs (a fresh key per run would sign
    every frame differently), so the fault records, frames and MACs included, are equal."""
    faults = [parse_fault(f) for f in FAULTS]
    simulate(
        load_scenario("launch_flat", SHORT), tmp_path / "sim", seed=3, run_id=77, faults=faults,
        auth=TEST_AUTH,
    )  # fmt: skip
    run_processes(
        "launch_flat", SHORT, udp_spec, tmp_path / "run", clock="lockstep", seed=3, out=None,
        run_id=77, faults=faults, auth=TEST_AUTH,
    )  # fmt: skip
    sim, run = (tmp_path / d for d in ("sim", "run"))
    assert (sim / "faults.jsonl").read_text() == (run / "faults.jsonl").read_text()
    diffs = trace_differences(sim / "bus.log", run / "bus.log", protocol)
    assert diffs == [], "\n".join(diffs[:10])
    # not vacuous: every fault acted
    events = [json.loads(x) for x in (run / "faults.jsonl").read_text().splitlines()]
    assert {e["fault"] for e in events} == {f.text for f in faults}
    for role in ("ecu", "tcu", "tcu.2", "plant"):
        assert json.loads((run / "nodes" / f"{role}.json").read_text())["steps"] > 0, role
    for folder in (sim, run):  # the spoofed commands (10 per step, 3 steps): none taken
        plant = json.loads((folder / "nodes" / "plant.json").read_text())
        assert plant["rx_rejected"].get("mac") == 30, plant["rx_rejected"]
    # the same reactions, from the same log
    from hil.analysis.fault_reactions import fault_reactions

    assert fault_reactions(sim, load_trace(sim / "bus.log", protocol).series) == fault_reactions(
        run, load_trace(run / "bus.log", protocol).series
    )


def _udp(port: int) -> can.BusABC:
    return open_bus(resolve_bus("udp_multicast", port=port))


def test_the_gateway_forwards_both_ways_with_faults_on_the_wire(protocol, tmp_path) -> None:
    from hil.protocol import Sender

    ports = random.Random(os.urandom(8)).sample(range(port_range()[0], port_range()[1] + 1), 2)
    vehicle_side, bench_side = _udp(ports[0]), _udp(ports[1])
    vehicle_gw, bench_gw = _udp(ports[0]), _udp(ports[1])
    plan = FaultPlan(
        [
            parse_fault("drop:target=tcu,message=PLANT_Driveline,rate=1.0"),
            parse_fault("corrupt_crc:message=TCU_ClutchCmd"),
        ],
        1,
    )
    gateway = Gateway(vehicle_gw, bench_gw, plan)
    thread = threading.Thread(target=gateway.run, args=(10.0,), daemon=True)
    thread.start()
    sender = Sender(protocol)
    # the plant signs (SecOC): PLANT_Driveline's crypto PDU (0x203) is dropped with it
    signed = Sender(protocol, AuthConfig(TEST_AUTH.keys, TEST_AUTH.epoch).session(master=True))
    try:
        time.sleep(0.1)
        vehicle_side.send(sender.message(HilTick(0, RunState.RUNNING, 5)))
        time.sleep(0.1)
        for _ in range(10):
            for frame in signed.frames(PlantDriveline(10.0, 1.0, 2.0)):
                vehicle_side.send(frame)
            vehicle_side.send(sender.message(PlantVehicle(0.3, 10.0, 0.0)))
            bench_side.send(sender.message(TcuClutchCmd(1, 4.0)))
            time.sleep(0.01)
        got: dict[str, list[can.Message]] = {"bench": [], "vehicle": []}
        own = {"bench": {0x100}, "vehicle": {0x080, 0x200, 0x201, 0x203}}  # each side's echoes
        deadline = time.monotonic() + 5.0  # until every frame is in (wall time only bounds it)
        while time.monotonic() < deadline and (len(got["bench"]) < 11 or len(got["vehicle"]) < 10):
            for side, bus in (("bench", bench_side), ("vehicle", vehicle_side)):
                msg = bus.recv(0.01)
                if msg is not None and msg.arbitration_id not in own[side]:
                    got[side].append(msg)
    finally:
        gateway.stop()
        thread.join(5.0)
        for bus in (vehicle_side, bench_side, vehicle_gw, bench_gw):
            bus.shutdown()
    ids = lambda side: [m.arbitration_id for m in got[side]]  # noqa: E731
    assert ids("bench").count(0x080) == 1 and ids("bench").count(0x201) == 10
    assert 0x200 not in ids("bench"), "PLANT_Driveline is dropped on its way to the TCU"
    assert 0x203 not in ids("bench"), "its crypto PDU with it"
    cmds = [m for m in got["vehicle"] if m.arbitration_id == 0x100]
    assert len(cmds) == 10
    from hil.protocol import FrameError

    for m in cmds:  # forwarded with a wrong CRC byte: the vehicle side rejects them
        with pytest.raises(FrameError, match="CRC"):
            protocol.decode(m.arbitration_id, m.data)
    path = gateway.write(tmp_path)
    events = [json.loads(x) for x in path.read_text().splitlines()]
    assert sorted(e["kind"] for e in events) == ["corrupt_crc"] * 10 + ["drop"] * 10


def _first(bus: can.BusABC, frame_id: int, timeout_s: float = 3.0) -> can.Message | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id == frame_id:
            return msg
    return None


def test_on_a_bus_without_echoes_the_gateway_forwards_a_copy_of_a_frame_it_forwarded(
    protocol,
) -> None:
    """udp gives no node its own frames back: a copy of a frame the gateway forwarded onto the
    vehicle bus is another node's (a replay) and goes to the bench like any frame, not taken
    once for the gateway's echo."""
    from hil.protocol import Sender

    ports = random.Random(os.urandom(8)).sample(range(port_range()[0], port_range()[1] + 1), 2)
    vehicle_side, bench_side = _udp(ports[0]), _udp(ports[1])
    vehicle_gw, bench_gw, attacker = _udp(ports[0]), _udp(ports[1]), _udp(ports[0])
    gateway = Gateway(vehicle_gw, bench_gw, FaultPlan([], 1))
    thread = threading.Thread(target=gateway.run, args=(10.0,), daemon=True)
    thread.start()
    try:
        time.sleep(0.1)
        bench_side.send(Sender(protocol).message(TcuClutchCmd(1, 4.0)))
        forwarded = _first(vehicle_side, 0x100)
        assert forwarded is not None, "the command never reached the vehicle bus"
        attacker.send(
            can.Message(arbitration_id=0x100, data=bytes(forwarded.data), is_extended_id=False)
        )
        replay = _first(bench_side, 0x100)
    finally:
        gateway.stop()
        thread.join(5.0)
        for bus in (vehicle_side, bench_side, vehicle_gw, bench_gw, attacker):
            bus.shutdown()
    assert replay is not None and bytes(replay.data) == bytes(forwarded.data)
    assert gateway.forwarded == [1, 1]
