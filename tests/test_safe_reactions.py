"""Safe reactions over the in-process bus (`hil sim` with fault-injection hooks): the plant's
limp home when the TCU dies, isolated lost frames bridged by the TCU (20 % random loss of its
inputs), and the TCU's command-tracking monitor."""

from __future__ import annotations

import dataclasses
import json
import random

import can
import numpy as np
import pytest

from firmware_sim.tcu.params import TcuParams
from firmware_sim.values import FaultCode, TcuState
from hil.analysis.report import load_trace, write_report
from hil.faults.hooks import sender_of
from hil.plant.params import ActuatorParams
from hil.protocol import Protocol
from hil.protocol.secoc import derive_keys
from hil.run.keys import RunAuth
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

pytestmark = pytest.mark.slow

PROTOCOL = Protocol()
TEST_AUTH = RunAuth(derive_keys(bytes(range(16))), 0x5EC0C, "test key")
"""A known key: the hooks that rewrite a node's frames sign them as that node (`sender_of`)."""
TCU_IDS = {s.frame_id for s in PROTOCOL.specs.values() if "TCU" in s.senders}
TCU_INPUT_IDS = {
    PROTOCOL.spec(name).frame_id
    for name in ("ECU_EngineStatus", "PLANT_Driveline", "PLANT_Vehicle", "DRIVER_Input")
}
TICK_ID = PROTOCOL.spec("HIL_Tick").frame_id


def _step_tracker():
    """The step index of the last HIL_Tick a hook saw (-1 before the first)."""
    state = {"step": -1}

    def track(msg: can.Message) -> None:
        if msg.arbitration_id == TICK_ID:
            state["step"] = PROTOCOL.decode(msg.arbitration_id, msg.data).message.step_index

    return state, track


def _tcu_dies_at(step: int):
    """Hooks for the ECU and the plant that drop every TCU frame from `step` on: what they see
    when the TCU dies. (The plant sends the tick and never receives it: the ECU's hook follows
    it for both; in each step the ECU receives the tick before the plant the TCU's replies.)"""
    state, track = _step_tracker()

    def ecu(msg: can.Message) -> can.Message | None:
        track(msg)
        return None if msg.arbitration_id in TCU_IDS and state["step"] >= step else msg

    def plant(msg: can.Message) -> can.Message | None:
        return None if msg.arbitration_id in TCU_IDS and state["step"] >= step else msg

    return {"ecu": ecu, "plant": plant}


def test_the_clutch_opens_at_the_limp_home_rate_when_the_tcu_dies(tmp_path) -> None:
    """The TCU dies mid-launch (slipping clutch): the actuator opens the clutch at its
    limp-home rate, the engine does not stall, console and report name the limp home."""
    dies = 270  # 2.7 s: in the slip phase of launch_flat
    simulate(
        load_scenario("launch_flat", ["run.duration_s=4.5"]),
        tmp_path,
        hooks=_tcu_dies_at(dies),
    )
    trace = load_trace(tmp_path / "bus.log", PROTOCOL)
    drv = trace.series["PLANT_Driveline"]
    t, x = drv["t_s"], drv["ThrowoutPosMeas"]
    rate = ActuatorParams().limp_home_rate_mm_s
    x_dead = float(np.median(x[(t >= dies * 0.01 - 0.03) & (t < dies * 0.01)]))
    assert x_dead > 4.5, "the clutch was not slipping when the TCU died"
    # The command times out after 3 cycles; then the set-point falls at the limp-home rate.
    opened = t[(t > dies * 0.01) & (x < 0.2)]
    assert opened.size, "the clutch never opened"
    t_open = float(opened[0]) - dies * 0.01
    expected = x_dead / rate
    assert expected - 0.02 <= t_open <= expected + 0.1, (t_open, expected)
    assert np.all(x[t > opened[0] + 0.05] < 0.2), "the clutch did not stay open"
    # Falling at the rate: not faster than the ramp (what the actuator's lag allows).
    falling = (t > dies * 0.01 + 0.04) & (t < dies * 0.01 + 0.04 + t_open - 0.1)
    slope = np.polyfit(t[falling], x[falling], 1)[0]
    assert slope == pytest.approx(-rate, rel=0.15), slope
    truth = trace.series["HIL_TruthEngine"]
    assert not truth["Stalled"].any() and truth["MinEngineSpeed"].min() > 60.0
    assert trace.series["ECU_EngineStatus"]["EngineSpeed"].min() > 60.0
    console = (tmp_path / "nodes" / "plant.txt").read_text()
    assert (
        f"TCU_ClutchCmd timed out: actuator limp home: clutch opening at {rate:g} mm/s" in console
    )
    metrics = write_report(tmp_path)
    assert metrics["stalled"] is False
    limp = [r for r in metrics["reactions"] if r["node"] == "plant"]
    assert [r["message"] for r in limp] == ["TCU_ClutchCmd"], metrics["reactions"]
    assert "limp home" in limp[0]["reaction"] and limp[0]["recovered_t_s"] is None


def test_limp_home_hold_keeps_the_last_command(tmp_path) -> None:
    """limp_home = "hold": the clutch stays where the TCU left it (what the rig did before)."""
    dies = 270
    simulate(
        load_scenario("launch_flat", ["run.duration_s=3.5", 'actuator.limp_home="hold"']),
        tmp_path,
        hooks=_tcu_dies_at(dies),
    )
    drv = load_trace(tmp_path / "bus.log", PROTOCOL).series["PLANT_Driveline"]
    t, x = drv["t_s"], drv["ThrowoutPosMeas"]
    x_dead = float(np.median(x[(t >= 2.67) & (t < 2.7)]))
    assert np.all(np.abs(x[t > 2.8] - x_dead) < 0.5)
    assert "last command held" in (tmp_path / "nodes" / "plant.txt").read_text()


def _lossy(rate: float, seed: int, counts: dict[str, int]):
    """Drops each frame of the TCU's inputs with probability `rate` (seeded) on its way to it."""
    rng = random.Random(seed)

    def hook(msg: can.Message) -> can.Message | None:
        if msg.arbitration_id not in TCU_INPUT_IDS:
            return msg
        counts["inputs"] += 1
        if rng.random() < rate:
            counts["dropped"] += 1
            return None
        return msg

    return hook


def _launch(run_dir) -> dict:
    metrics = write_report(run_dir)
    assert len(metrics["launches"]) == 1
    return metrics["launches"][0] | {"stalled": metrics["stalled"]}


@pytest.mark.parametrize("seed", [1, 2])
def test_a_launch_with_20_percent_loss_of_the_tcu_inputs_locks_up(tmp_path, seed) -> None:
    """Isolated lost frames are bridged: with 20 % of the TCU's input frames lost at random the
    launch locks up without a stall, close to the clean run, and the TCU never faults."""
    scenario = load_scenario("launch_flat", ["run.duration_s=5.5"])
    simulate(scenario, tmp_path / "clean")
    clean = _launch(tmp_path / "clean")
    counts = {"inputs": 0, "dropped": 0}
    simulate(scenario, tmp_path / "lossy", hooks={"tcu": _lossy(0.2, seed, counts)})
    assert counts["dropped"] / counts["inputs"] == pytest.approx(0.2, abs=0.02), counts
    lossy = _launch(tmp_path / "lossy")
    assert lossy["stalled"] is False and lossy["lockup_time_s"] is not None, lossy
    assert lossy["engagement_time_s"] == pytest.approx(clean["engagement_time_s"], abs=0.3)
    cmd = load_trace(tmp_path / "lossy" / "bus.log", PROTOCOL).series["TCU_ClutchCmd"]
    # (At start-up an input not yet received is a fault: never bridged.)
    running = cmd["t_s"] >= 0.1
    assert not np.any(cmd["TcuState"][running] == TcuState.FAULT), "a lost frame faulted the TCU"
    # Not vacuous: the receiver did time inputs out (3 cycles), the firmware bridged them.
    stats = json.loads((tmp_path / "lossy" / "nodes" / "tcu.json").read_text())
    assert sum(e["event"] == "timeout" for e in stats["events"]) >= 3, stats["events"]


def test_a_lasting_loss_still_faults_after_the_debounce(tmp_path) -> None:
    """The bridging has an end: PLANT_Driveline lost for good from 2.5 s is FAULT (plant
    timeout) once the receiver's timeout and the debounce are over, and stays FAULT."""
    state, track = _step_tracker()
    lost_id = PROTOCOL.spec("PLANT_Driveline").frame_id

    def hook(msg: can.Message) -> can.Message | None:
        track(msg)
        return None if msg.arbitration_id == lost_id and state["step"] + 1 >= 250 else msg

    simulate(load_scenario("launch_flat", ["run.duration_s=3.5"]), tmp_path, hooks={"tcu": hook})
    trace = load_trace(tmp_path / "bus.log", PROTOCOL)
    cmd, diag = trace.series["TCU_ClutchCmd"], trace.series["TCU_Diag"]
    p = TcuParams()
    t_fault = 2.5 + 0.03 + (p.input_debounce_steps - 1) * p.dt_s  # timeout, then the debounce
    faulted = cmd["t_s"][cmd["TcuState"] == TcuState.FAULT]
    assert faulted.size and faulted[0] == pytest.approx(t_fault, abs=0.015), faulted[:3]
    assert np.all(cmd["TcuState"][cmd["t_s"] >= faulted[0]] == TcuState.FAULT)
    assert np.all(diag["FaultCode"][diag["t_s"] > t_fault + 0.01] == FaultCode.PLANT_TIMEOUT)


def _stuck_actuator(from_step: int, position_mm: float):
    """Hooks that rewrite every TCU_ClutchCmd on its way to the plant (a valid frame, in
    sequence) and, from `from_step`, command `position_mm` instead of the TCU's position: an
    actuator that no longer follows the TCU."""
    state, track = _step_tracker()
    sender, session = sender_of(PROTOCOL, TEST_AUTH, "tcu")  # signs as the TCU
    cmd_id = PROTOCOL.spec("TCU_ClutchCmd").frame_id

    def ecu(msg: can.Message) -> can.Message:
        track(msg)
        return msg

    def plant(msg: can.Message) -> can.Message:
        if msg.arbitration_id != cmd_id:
            return msg
        cmd = PROTOCOL.decode(msg.arbitration_id, msg.data).message
        if state["step"] >= from_step:
            cmd = dataclasses.replace(cmd, throwout_pos_cmd_mm=position_mm)
        session.step = max(state["step"], 0)
        out = sender.message(cmd)
        out.timestamp = msg.timestamp
        return out

    return {"ecu": ecu, "plant": plant}


def test_a_bearing_that_does_not_follow_the_command_faults_the_tcu(tmp_path) -> None:
    """The actuator obeys another command (0 mm) from 2.5 s, mid-launch: the TCU's tracking
    monitor sees the bearing away from its command and enters FAULT (ActuatorTracking) within
    the monitor time: torque request released, clutch commanded open."""
    p = TcuParams()
    start = 250
    simulate(
        load_scenario("launch_flat", ["run.duration_s=3.5"]),
        tmp_path,
        hooks=_stuck_actuator(start, 0.0),
        auth=TEST_AUTH,
    )
    trace = load_trace(tmp_path / "bus.log", PROTOCOL)
    cmd, diag, req = (trace.series[n] for n in ("TCU_ClutchCmd", "TCU_Diag", "TCU_EngineTorqueReq"))
    before = cmd["t_s"] < start * 0.01
    assert np.any(cmd["TcuState"][before] == TcuState.LAUNCH) and not np.any(
        cmd["TcuState"][before & (cmd["t_s"] >= 0.1)] == TcuState.FAULT
    )
    tracking = diag["t_s"][diag["FaultCode"] == FaultCode.ACTUATOR_TRACKING]
    assert tracking.size, "no tracking fault"
    # The command is applied from step start + 1; the bearing leaves the band within a step or
    # two (200 mm/s), the fault follows tracking_time_s later.
    delay = float(tracking[0]) - (start + 1) * 0.01
    assert p.tracking_time_s - 0.01 - 1e-9 <= delay <= p.tracking_time_s + 0.04, delay
    at = cmd["t_s"] == tracking[0]
    assert cmd["TcuState"][at][0] == TcuState.FAULT and cmd["ThrowoutPosCmd"][at][0] == 0.0
    assert req["RequestMode"][req["t_s"] == tracking[0]][0] == 0
    assert not trace.series["HIL_TruthEngine"]["Stalled"].any()


@pytest.mark.parametrize("name", ["launch_flat", "launch_uphill", "repeated_launches"])
def test_no_tracking_fault_on_the_normal_launches(tmp_path, name) -> None:
    simulate(load_scenario(name), tmp_path)
    trace = load_trace(tmp_path / "bus.log", PROTOCOL)
    codes = set(trace.series["TCU_Diag"]["FaultCode"].tolist())
    assert FaultCode.ACTUATOR_TRACKING not in codes, codes
    assert all(m["lockup_time_s"] is not None for m in write_report(tmp_path)["launches"])


def test_the_ecu_dies_mid_launch_in_a_process_run(udp_spec, tmp_path) -> None:
    """The ECU process fails at step 270 (realtime, three processes): the run exits non-zero
    naming the ECU, keeps every node's statistics, writes metrics.json for the partial log
    marked incomplete; the plant's engine loses its torque (fuel cut) and runs down, the TCU
    enters FAULT (ECU timeout) and opens the clutch."""
    from hil.run.processes import RunError, run_processes

    dies = 270
    with pytest.raises(RunError, match="node ECU exited with code 3") as info:
        run_processes(
            "launch_flat",
            ["run.duration_s=5.5"],
            udp_spec,
            tmp_path,
            clock="realtime",
            out=None,
            node_args={"ecu": ["--die-at-step", str(dies)]},
        )
    assert info.value.failed_node == "ECU"
    for role in ("ecu", "tcu", "plant"):
        stats = json.loads((tmp_path / "nodes" / f"{role}.json").read_text())
        assert stats["steps"] > 0, role
    assert "died at step" in (tmp_path / "nodes" / "ecu.txt").read_text()
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["run_complete"] is False and metrics["failed_node"] == "ECU"
    assert any(
        r["node"] == "plant" and r["message"] == "ECU_EngineStatus" and "fuel cut" in r["reaction"]
        for r in metrics["reactions"]
    ), metrics["reactions"]
    trace = load_trace(tmp_path / "bus.log", PROTOCOL)
    ecu_t = trace.series["ECU_EngineStatus"]["t_s"]
    t_dead = float(ecu_t.max())
    assert ecu_t.size <= dies + 2
    # The engine runs down: the crank speed after the ECU's last frame falls.
    crank = trace.series["PLANT_Crank"]
    after = crank["t_s"] > t_dead + 0.1
    assert after.sum() > 20, "the run did not go on after the ECU died"
    speed = crank["CrankSpeed"][after]
    assert speed[-1] < speed[0] - 20.0, (speed[0], speed[-1])
    cmd, diag = trace.series["TCU_ClutchCmd"], trace.series["TCU_Diag"]
    late = cmd["t_s"] > t_dead + 0.2
    assert np.all(cmd["TcuState"][late] == TcuState.FAULT)
    assert np.all(cmd["ThrowoutPosCmd"][late] == 0.0)
    assert np.all(diag["FaultCode"][diag["t_s"] > t_dead + 0.2] == FaultCode.ECU_TIMEOUT)
    drv = trace.series["PLANT_Driveline"]
    assert np.all(drv["ThrowoutPosMeas"][drv["t_s"] > t_dead + 0.3] < 0.3), "clutch not opened"


def test_stall_and_min_engine_speed_agree_when_the_ecu_stops_early(tmp_path) -> None:
    """Every frame to the ECU is dropped from step 270 (mid-launch): it stops stepping and
    sending, the plant cuts the fuel, the TCU opens the clutch and the engine runs down below
    the stall speed (at about 8.2 s, its friction alone). The report
    takes the stall flag and the minimum engine speed from one source (HIL_TruthEngine, the
    plant's truth over its whole run): stalled, with a minimum below the stall speed - not the
    last ECU frames' minimum."""
    scenario = load_scenario("launch_flat", ["run.duration_s=9.5"])
    stall_rad_s = scenario.plant_params().engine.stall_speed_rad_s
    stops = 270
    state, track = _step_tracker()

    def ecu(msg: can.Message) -> can.Message | None:
        track(msg)
        return None if state["step"] >= stops else msg

    simulate(scenario, tmp_path, hooks={"ecu": ecu})
    trace = load_trace(tmp_path / "bus.log", PROTOCOL)
    ecu_speed = trace.series["ECU_EngineStatus"]["EngineSpeed"]
    assert ecu_speed.size <= stops + 1, "the ECU went on sending"
    assert ecu_speed.min() > stall_rad_s  # what the ECU saw before it stopped
    truth = trace.series["HIL_TruthEngine"]
    assert truth["t_s"].size >= 949, "the plant did not run on"
    metrics = write_report(tmp_path)
    assert metrics["stalled"] is True
    assert metrics["min_engine_speed_rad_s"] < stall_rad_s
    # One source: the reported minimum is the plant's running minimum at the end of the run,
    # at most the lowest 10 ms sample of the true speed (the plant integrates in finer steps).
    assert metrics["min_engine_speed_rad_s"] == pytest.approx(truth["MinEngineSpeed"][-1])
    assert metrics["min_engine_speed_rad_s"] <= truth["TrueEngineSpeed"].min() + 0.005
    # min < stall speed iff stalled, frame by frame over the plant's whole run
    below = truth["MinEngineSpeed"] < stall_rad_s
    assert np.array_equal(below, truth["Stalled"] > 0.5)
    # the same run without the hook: no stall, and a minimum above the stall speed
    simulate(scenario, tmp_path / "ok")
    ok = write_report(tmp_path / "ok")
    assert ok["stalled"] is False and ok["min_engine_speed_rad_s"] > stall_rad_s
