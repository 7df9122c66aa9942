"""The closed loop over CAN: three processes vs the in-process sim, realtime metrics, orchestration,
safe reactions to lost inputs, and HIL_Truth never reaching the firmware."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest

from firmware_sim.tcu.params import TcuParams
from hil.analysis.report import load_trace, trace_differences, write_report
from hil.plant.plant import ClutchState
from hil.protocol import Protocol, Sender
from hil.protocol.messages import HilTruth, HilTruthEngine, HilTruthVehicle
from hil.protocol.values import DriverPhase
from hil.run.processes import run_processes
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

#: A timed-out input is bridged by the TCU for input_debounce_steps - 1 steps before FAULT.
BRIDGE_S = (TcuParams().input_debounce_steps - 1) * 0.01

pytestmark = pytest.mark.slow
SHORT = ["run.duration_s=5.0"]  # the launch (request at 2.0 s) locks up at about 3.4 s


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_lockstep_processes_equal_the_in_process_sim(protocol, udp_spec, tmp_path) -> None:
    sim_dir = tmp_path / "sim"
    simulate(load_scenario("launch_flat", SHORT), sim_dir, seed=3, run_id=4242)
    run_dir = tmp_path / "run"
    result = run_processes(
        "launch_flat", SHORT, udp_spec, run_dir, clock="lockstep", seed=3, out=None, run_id=4242
    )
    assert result.steps == 500
    diffs = trace_differences(sim_dir / "bus.log", run_dir / "bus.log", protocol)
    assert diffs == [], "lockstep trace differs from hil sim:\n" + "\n".join(diffs)
    # Not vacuous: every message of the protocol is in the trace, with a frame per step.
    trace = load_trace(run_dir / "bus.log", protocol)
    for name in (
        "ECU_EngineStatus",
        "TCU_ClutchCmd",
        "TCU_EngineTorqueReq",
        "PLANT_Driveline",
        "HIL_Truth",
        "HIL_TruthEngine",
    ):
        assert len(trace.series[name]["t_s"]) >= 500, name
    assert trace.series["TCU_ClutchCmd"]["TcuState"].max() >= 2, "the launch never reached lock-up"
    for role in ("ecu", "tcu", "plant"):
        stats = result.nodes[role]
        assert stats["reply_timeouts"] == 0 and sum(stats["rx_rejected"].values()) == 0, (
            role,
            stats,
        )


@pytest.mark.realtime
def test_realtime_default_launch_over_the_host_local_bus(udp_spec, tmp_path) -> None:
    run_dir = tmp_path / "rt"
    result = run_processes("launch_flat", [], udp_spec, run_dir, clock="realtime", out=None)
    metrics = write_report(run_dir)
    expected = {
        "engagement_time_s",
        "stalled",
        "min_engine_speed_rad_s",
        "lockup_slip_accel_rad_s2",
        "max_jerk_m_s3",
        "dissipated_energy_j",
        "kisspoint_true_mm",
        "kisspoint_estimate_mm",
        "kisspoint_error_mm",
        "id_iterations_max",
        "tcu_step_us_p50",
        "tcu_step_us_p99",
        "deadline_misses",
        "frames_logged",
        "frames_rejected",
    }
    assert expected <= set(metrics), expected - set(metrics)
    assert (
        json.loads((run_dir / "metrics.json").read_text())["frames_logged"]
        == metrics["frames_logged"]
    )
    assert metrics["stalled"] is False and metrics["min_engine_speed_rad_s"] > 60.0
    assert metrics["lockup_reached"], metrics["launches"]
    assert 0.3 < metrics["engagement_time_s"] < 3.0
    assert abs(metrics["kisspoint_error_after_first_launch_mm"]) < 0.1, metrics["launches"]
    # the step time on the bus (TCU_Diag.StepTime) is the node's own measurement
    node_p50 = result.nodes["tcu"]["step_us"]["p50"]
    assert abs(metrics["tcu_step_us_p50"] - node_p50) <= 0.1 * node_p50 + 5.0
    assert 1 <= metrics["id_iterations_max"] <= 8
    # the default launch dissipates ~6.6 kJ (hil sim); a launch from rest has a jerk (its bound
    # in real time, where host load shows in it, is the launch-quality issue's)
    assert 3e3 < metrics["dissipated_energy_j"] < 12e3
    assert metrics["max_jerk_m_s3"] > 1.0
    assert metrics["frames_rejected"] == 0
    assert metrics["frames_logged"] >= 10 * 650  # ten 10 ms messages over ~7 s
    assert result.nodes["tcu"]["clock"] == "realtime" and result.nodes["tcu"]["steps"] > 500
    for name in ("torques.png", "speeds.png", "throwout.png"):
        assert (run_dir / name).stat().st_size > 10_000


@pytest.mark.realtime
def test_a_dying_node_stops_the_run(udp_spec, tmp_path) -> None:
    run_dir = tmp_path / "dies"
    cmd = [
        sys.executable,
        "-m",
        "hil",
        "run",
        "launch_flat",
        "--clock",
        "realtime",
        "--out",
        str(run_dir),
        *udp_spec.to_cli_args(),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = {role: run_dir / "nodes" / f"{role}.ready" for role in ("ecu", "tcu", "plant")}
        deadline = time.monotonic() + 60
        while not all(p.exists() and p.read_text() for p in ready.values()):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "nodes did not start"
            time.sleep(0.1)
        pids = {role: int(p.read_text()) for role, p in ready.items()}
        time.sleep(1.0)
        os.kill(pids["tcu"], signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0
    assert "node TCU exited with code -9" in err, err
    time.sleep(0.5)
    assert not _pid_alive(pids["ecu"]) and not _pid_alive(pids["plant"]), "orphan node processes"


PROTOCOL = Protocol()


def _name(msg: can.Message) -> str:
    return PROTOCOL.spec_by_id(msg.arbitration_id).name


def _tick_tracker():
    state = {"step": -1}

    def track(msg: can.Message) -> None:
        if _name(msg) == "HIL_Tick":
            state["step"] = PROTOCOL.decode(msg.arbitration_id, msg.data).message.step_index

    return state, track


def test_lost_inputs_take_the_safe_reaction_and_recover(protocol, tmp_path) -> None:
    """PLANT_Driveline stops reaching the TCU, TCU_EngineTorqueReq stops reaching the ECU, mid-launch."""
    lost = range(250, 280)  # steps 2.50..2.79 s: inside the slip phase
    tcu_state, tcu_track = _tick_tracker()
    ecu_state, ecu_track = _tick_tracker()

    def tcu_hook(msg):
        tcu_track(msg)
        if _name(msg) == "PLANT_Driveline" and tcu_state["step"] + 1 in lost:
            return None
        return msg

    def ecu_hook(msg):
        ecu_track(msg)
        if _name(msg) == "TCU_EngineTorqueReq" and ecu_state["step"] in lost:
            return None
        return msg

    simulate(load_scenario("launch_flat"), tmp_path, hooks={"tcu": tcu_hook, "ecu": ecu_hook})
    trace = load_trace(tmp_path / "bus.log", protocol)
    cmd = trace.series["TCU_ClutchCmd"]
    req = trace.series["TCU_EngineTorqueReq"]
    ecu = trace.series["ECU_EngineStatus"]
    t = cmd["t_s"]
    fault = (t >= 2.53 + BRIDGE_S) & (t < 2.80)
    assert (cmd["TcuState"][fault] == 5).all(), "TCU not in FAULT while its driveline input is lost"
    assert (req["RequestMode"][fault] == 0).all(), "torque request not released in FAULT"
    assert cmd["ThrowoutPosCmd"][(t >= 2.65) & (t < 2.80)].max() < 4.0, "clutch not opened in FAULT"
    assert (cmd["TcuState"][t < 2.5] != 5).all() and (cmd["TcuState"][t > 2.95] != 5).all(), (
        "no recovery"
    )
    # The ECU, without a valid request, fell back to the driver's demand (RequestHonoured = 0).
    te = ecu["t_s"]
    assert (ecu["RequestHonoured"][(te >= 2.54) & (te < 2.80)] == 0).all()
    stats = json.loads((tmp_path / "nodes" / "tcu.json").read_text())
    assert {"event": "timeout", "message": "PLANT_Driveline"}.items() <= stats["events"][0].items()
    assert any(e["event"] == "recovered" for e in stats["events"])
    metrics = write_report(tmp_path)
    assert metrics["stalled"] is False


def test_hil_truth_never_reaches_the_tcu(protocol, tmp_path) -> None:
    """Scrambling every HIL_Truth, HIL_TruthEngine and HIL_TruthVehicle frame on its way to the
    TCU changes nothing the TCU sends."""
    for name in ("HIL_Truth", "HIL_TruthEngine", "HIL_TruthVehicle"):
        assert protocol.specs[name].receivers == (), name
    sender = Sender(protocol)

    def scramble(msg):
        if _name(msg) == "HIL_Truth":
            return sender.message(HilTruth(123.4, 9.0, -600.0, 15.0, ClutchState.SLIPPING, 5))
        if _name(msg) == "HIL_TruthEngine":
            return sender.message(HilTruthEngine(12.0, -40.0, 3.0, True))
        if _name(msg) == "HIL_TruthVehicle":
            return sender.message(HilTruthVehicle(-1234.5, False, DriverPhase.BRAKE, 3.9, 1450))
        return msg

    scenario = load_scenario("launch_flat", ["run.duration_s=4.5"])
    simulate(scenario, tmp_path / "a", seed=5)
    simulate(scenario, tmp_path / "b", seed=5, hooks={"tcu": scramble})
    diffs = trace_differences(tmp_path / "a" / "bus.log", tmp_path / "b" / "bus.log", Protocol())
    assert diffs == [], diffs


def test_a_lost_crank_sensor_is_flagged_and_the_tcu_backs_off(protocol, tmp_path) -> None:
    """PLANT_Crank stops reaching the ECU mid-launch: the ECU goes limp home and says so
    (SpeedValid = 0), the TCU treats it as an ECU fault, and both recover."""
    lost = range(250, 280)
    state, track = _tick_tracker()

    def ecu_hook(msg):
        track(msg)
        if _name(msg) == "PLANT_Crank" and state["step"] + 1 in lost:
            return None
        return msg

    simulate(load_scenario("launch_flat"), tmp_path, hooks={"ecu": ecu_hook})
    trace = load_trace(tmp_path / "bus.log", protocol)
    ecu, cmd, diag = (
        trace.series["ECU_EngineStatus"],
        trace.series["TCU_ClutchCmd"],
        trace.series["TCU_Diag"],
    )
    t = ecu["t_s"]
    blind = (t >= 2.53) & (t < 2.80)
    assert (ecu["SpeedValid"][blind] == 0).all() and (ecu["SpeedValid"][t < 2.5] == 1).all()
    assert ecu["EngineTorqueActual"][(t >= 2.7) & (t < 2.80)].max() < 10.0, "limp home torque"
    tc = cmd["t_s"]
    assert (cmd["TcuState"][(tc >= 2.54 + BRIDGE_S) & (tc < 2.80)] == 5).all()
    td = diag["t_s"]
    assert (diag["FaultEcuTimeout"][(td >= 2.54 + BRIDGE_S) & (td < 2.80)] == 1).all()
    assert (ecu["SpeedValid"][t > 2.85] == 1).all() and (cmd["TcuState"][tc > 3.0] != 5).all()


def test_the_report_from_the_bus_agrees_with_the_can_free_closed_loop(tmp_path) -> None:
    """Same scenario and seed, the closed loop's messages through the DBC codec: the report
    from the bus only quantises the plant's truth (0.1 Nm, 0.01 rad/s, 0.001 mm)."""
    from hil.run.closedloop import launch_metrics, run_closed_loop

    simulate(load_scenario("launch_flat"), tmp_path, seed=4)
    bus = write_report(tmp_path)["launches"][0]
    ref = launch_metrics(run_closed_loop("launch_flat", seed=4, quantise=True))[0]
    assert bus["engagement_time_s"] == pytest.approx(ref.engagement_time_s, abs=0.021)
    assert bus["slip_accel_at_lockup_rad_s2"] == pytest.approx(
        ref.slip_accel_at_lockup_rad_s2, abs=3.0
    )
    assert bus["max_jerk_m_s3"] == pytest.approx(ref.max_jerk_m_s3, rel=0.1, abs=1.0)
    assert bus["clutch_energy_j"] == pytest.approx(ref.clutch_energy_j, rel=0.02)
    assert bus["kisspoint_error_mm"] == pytest.approx(ref.kisspoint_error_mm, abs=0.01)
    # both the plant's true engine speed (HIL_TruthEngine, 0.01 rad/s on the bus)
    assert bus["min_engine_speed_rad_s"] == pytest.approx(ref.min_engine_speed_rad_s, abs=0.006)


def test_a_restarted_sender_is_resynchronised_without_restarting_the_others(
    protocol, tmp_path
) -> None:
    """From step 307 the TCU's torque requests reach the ECU as from a restarted TCU (alive counter
    starting again at 0, SecOC freshness counter at the current step, signed with the TCU's
    key): the ECU rejects them by their counter, times the message out, resyncs and follows
    again, without restarting anything else; never a MAC or freshness rejection."""
    from hil.faults.hooks import sender_of
    from hil.protocol.secoc import derive_keys
    from hil.run.keys import RunAuth

    auth = RunAuth(derive_keys(bytes(range(16))), 0x5EC0C, "test key")
    state, track = _tick_tracker()
    restarted, session = sender_of(protocol, auth, "tcu")

    def ecu_hook(msg):
        track(msg)
        # from step 307 (not a multiple of 15: the counter jumps)
        if _name(msg) == "TCU_EngineTorqueReq" and state["step"] >= 307:
            session.step = state["step"]
            return restarted.message(protocol.decode(msg.arbitration_id, msg.data).message)
        return msg

    simulate(
        load_scenario("launch_flat", ["run.duration_s=4.5"]),
        tmp_path,
        hooks={"ecu": ecu_hook},
        auth=auth,
    )
    stats = json.loads((tmp_path / "nodes" / "ecu.json").read_text())
    rejected = stats["rx_rejected"].get("alive counter out of sequence", 0)
    assert 1 <= rejected <= 4, stats["rx_rejected"]
    assert set(stats["rx_rejected"]) == {"alive counter out of sequence"}, stats["rx_rejected"]
    events = [(e["event"], e["message"]) for e in stats["events"]]
    assert events == [("timeout", "TCU_EngineTorqueReq"), ("recovered", "TCU_EngineTorqueReq")]
    ecu = load_trace(tmp_path / "bus.log", protocol).series["ECU_EngineStatus"]
    back = (ecu["t_s"] >= 3.15) & (ecu["t_s"] < 3.45)  # resynchronised, still in the slip phase
    assert (ecu["RequestHonoured"][back] == 1).all(), "the ECU does not follow the restarted TCU"


def test_a_node_without_its_start_signal_gives_up_naming_the_file(udp_spec, tmp_path) -> None:
    from hil.run.node_main import run_node

    never = tmp_path / "plant.start"
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match="no start signal .*plant.start"):
        run_node(
            "plant",
            udp_spec,
            load_scenario("launch_flat", SHORT),
            clock="lockstep",
            ready_path=tmp_path / "plant.ready",
            start_path=never,
            idle_timeout_s=0.3,
        )
    assert (tmp_path / "plant.ready").exists()
    assert time.monotonic() - t0 < 30.0
