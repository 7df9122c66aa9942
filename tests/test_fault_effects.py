"""Each fault kind's effect on a short `hil sim` run of launch_flat, as a controls engineer
checks it: the TCU's reaction (state, latency in cycles, recovery) in metrics.json ``faults``,
what the receivers counted, what the bus log shows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from firmware_sim.tcu.params import TcuParams
from firmware_sim.values import TcuState
from hil.faults import parse_fault
from hil.faults.reaction import fault_reactions, injected_gaps
from hil.foreign import IntrusionError
from hil.inbox import TIMEOUT_CYCLES
from hil.logaudit import LogAudit
from hil.protocol import Protocol
from hil.report import compute_metrics, load_trace
from hil.run import simulate
from hil.scenario import load_scenario

pytestmark = pytest.mark.slow

PROTOCOL = Protocol()
P = TcuParams()
#: An input lost for good is FAULT after the receive timeout (3 cycles) and the firmware's
#: debounce (4 steps, the first of them the timeout's): 7 lost frames (docs of TcuParams), the
#: first step of the fault counted from 0 - within one cycle, as tests/test_safe_reactions.py.
FAULT_CYCLES = TIMEOUT_CYCLES + P.input_debounce_steps - 1
FAULT_LATENCY = (FAULT_CYCLES - 1, FAULT_CYCLES)


def _run(tmp_path, *faults: str, duration_s: float = 2.0, name: str = "run", seed: int = 1):
    folder = tmp_path / name
    scenario = load_scenario("launch_flat", [f"run.duration_s={duration_s}"])
    simulate(scenario, folder, seed=seed, faults=[parse_fault(f) for f in faults])
    trace = load_trace(folder / "bus.log", PROTOCOL)
    return folder, trace, fault_reactions(folder, trace.series)


def _stats(folder, role: str) -> dict:
    return json.loads((folder / "nodes" / f"{role}.json").read_text())


def test_20_percent_loss_at_the_tcu_still_locks_up_without_a_stall(tmp_path) -> None:
    folder, trace, (fault,) = _run(tmp_path, "drop:target=tcu,rate=0.2", duration_s=2.5)
    launch = compute_metrics(trace)["launches"][0]
    assert launch["lockup_time_s"] is not None and launch["min_engine_speed_rad_s"] > 60.0
    assert not trace.series["HIL_TruthEngine"]["Stalled"].any()
    inputs = 4 * 250  # ECU_EngineStatus, PLANT_Driveline, PLANT_Vehicle, DRIVER_Input per step
    assert fault["events"] == pytest.approx(0.2 * inputs, abs=0.03 * inputs)
    assert fault["reaction"]["tcu_state"] is None, "isolated losses are bridged, never FAULT"
    # the record: every dropped frame, on its way to the TCU
    events = [json.loads(x) for x in (folder / "faults.jsonl").read_text().splitlines()]
    assert len(events) == fault["events"] and {e["node"] for e in events} == {"tcu"}
    assert all(e["frame"]["id"] in (0x0C0, 0x200, 0x201, 0x300) for e in events)


def test_the_same_seed_gives_the_same_faults_and_another_seed_others(tmp_path) -> None:
    runs = [
        _run(tmp_path, f"drop:target=tcu,rate=0.2,seed={s}", duration_s=0.5, name=f"s{i}")[0]
        for i, s in enumerate((5, 5, 6))
    ]
    a, b, c = ((r / "faults.jsonl").read_text() for r in runs)
    assert a == b and a != c and a


def test_a_1_s_blackout_of_the_engine_status_faults_the_tcu_which_recovers(tmp_path) -> None:
    folder, trace, (fault,) = _run(
        tmp_path, "blackout:message=ECU_EngineStatus,start_s=1.0,duration_s=1.0", duration_s=2.5
    )
    reaction = fault["reaction"]
    assert reaction["tcu_state"] == "FAULT" and reaction["fault_code"] == "ECU_TIMEOUT"
    assert FAULT_LATENCY[0] <= reaction["latency_cycles"] <= FAULT_LATENCY[1]
    assert reaction["recovered"] is True and reaction["recovery_s"] <= 0.1
    assert fault["events"] == 100  # one frame per step kept off the wire
    ecu_t = trace.series["ECU_EngineStatus"]["t_s"]
    assert not np.any((ecu_t >= 1.0) & (ecu_t < 2.0)), "nobody receives it: not even the log"
    plant = [e["message"] for e in _stats(folder, "plant")["events"] if e["event"] == "timeout"]
    assert plant == ["ECU_EngineStatus"], "the plant's fuel cut"
    # the gap is the fault's own: the log is complete otherwise (the report's audit)
    audit = LogAudit(PROTOCOL, lockstep=True, first_step=0, injected=injected_gaps(folder))
    completeness = load_trace(folder / "bus.log", PROTOCOL, audit).completeness.as_dict()
    assert completeness["log_complete"] is True and completeness["lost_frames"] == 0
    assert completeness["injected_gap_steps"] == [[100, 199]]


def test_a_lost_crank_sensor_is_limp_home_at_the_ecu_and_a_fault_at_the_tcu(tmp_path) -> None:
    _, trace, (fault,) = _run(
        tmp_path, "sensor:sensor=crank_speed,mode=lost,start_s=1.0,duration_s=0.3"
    )
    ecu = trace.series["ECU_EngineStatus"]
    blind = (ecu["t_s"] >= 1.0 + TIMEOUT_CYCLES * 0.01) & (ecu["t_s"] < 1.3)
    assert np.all(ecu["SpeedValid"][blind] == 0) and np.all(
        ecu["SpeedValid"][ecu["t_s"] < 1.0] == 1
    )
    assert ecu["EngineTorqueActual"][(ecu["t_s"] >= 1.2) & (ecu["t_s"] < 1.3)].max() < 10.0
    assert fault["events"] == 30 and not np.any(
        (trace.series["PLANT_Crank"]["t_s"] >= 1.0) & (trace.series["PLANT_Crank"]["t_s"] < 1.3)
    )
    reaction = fault["reaction"]
    assert reaction["tcu_state"] == "FAULT" and reaction["fault_code"] == "ECU_TIMEOUT"
    assert reaction["latency_cycles"] <= FAULT_CYCLES + 1 and reaction["recovered"] is True


def test_a_stuck_actuator_is_a_tracking_fault(tmp_path) -> None:
    _, trace, (fault,) = _run(tmp_path, "actuator:mode=stuck,value=0.0,start_s=1.0")
    reaction = fault["reaction"]
    assert reaction["tcu_state"] == "FAULT" and reaction["fault_code"] == "ACTUATOR_TRACKING"
    # the plant's step k integrates up to its sample k: the bearing stops following in the
    # cycle before; the monitor then waits tracking_time_s (as tests/test_safe_reactions.py)
    tracking_cycles = round(P.tracking_time_s / 0.01)
    assert tracking_cycles - 1 <= reaction["latency_cycles"] <= tracking_cycles + 4
    assert not trace.series["HIL_TruthEngine"]["Stalled"].any()
    drv = trace.series["PLANT_Driveline"]
    assert drv["ThrowoutPosMeas"][drv["t_s"] > 1.2].max() < 0.1, "the bearing went to 0 mm"


def test_a_stuck_bearing_sensor_signal_in_the_plants_stack_is_a_tracking_fault(tmp_path) -> None:
    _, trace, (fault,) = _run(
        tmp_path, "stuck_signal:signal=PLANT_Driveline.ThrowoutPosMeas,value=2.0,start_s=1.0"
    )
    drv = trace.series["PLANT_Driveline"]
    assert np.all(drv["ThrowoutPosMeas"][drv["t_s"] >= 1.0] == 2.0)
    assert np.all(drv["ThrowoutPosMeas"][drv["t_s"] < 1.0] != 2.0)
    assert fault["reaction"]["fault_code"] == "ACTUATOR_TRACKING"


def test_the_ecu_killed_mid_launch_puts_the_tcu_in_its_safe_state(tmp_path) -> None:
    folder, trace, (fault,) = _run(tmp_path, "kill:node=ecu,start_s=1.2")
    assert trace.series["ECU_EngineStatus"]["t_s"].max() < 1.2, "the ECU went on sending"
    reaction = fault["reaction"]
    assert reaction["tcu_state"] == "FAULT" and reaction["fault_code"] == "ECU_TIMEOUT"
    assert reaction["latency_cycles"] <= FAULT_CYCLES and reaction["recovered"] is False
    cmd = trace.series["TCU_ClutchCmd"]
    late = cmd["t_s"] > 1.2 + 0.01 * FAULT_CYCLES
    assert np.all(cmd["TcuState"][late] == TcuState.FAULT) and np.all(
        cmd["ThrowoutPosCmd"][late] == 0.0
    )
    assert _stats(folder, "ecu")["steps"] == 120


def test_a_restarted_tcu_is_a_fresh_instance_after_its_downtime(tmp_path) -> None:
    folder, trace, (fault,) = _run(tmp_path, "restart:node=tcu,start_s=1.0,duration_s=0.5")
    cmd = trace.series["TCU_ClutchCmd"]
    t = cmd["t_s"]
    assert not np.any((t >= 1.0) & (t < 1.5)) and t.max() == pytest.approx(1.99)
    raw = [json.loads(x) for x in (folder / "faults.jsonl").read_text().splitlines()]
    assert [e["event"] for e in raw] == ["down", "started again (a fresh instance)"]
    assert [e["step"] for e in raw] == [100, 150]
    assert _stats(folder, "tcu")["steps"] == 100 and _stats(folder, "tcu.2")["steps"] == 50
    # the fresh TCU boots: FAULT until it has every input (as at the start of a run), then
    # out of it; the ECU and the plant resynchronise to its new alive counters
    after = cmd["TcuState"][t >= 1.5]
    assert after[0] == TcuState.FAULT and np.all(after[(t[t >= 1.5] >= 1.6)] != TcuState.FAULT)
    ecu_events = [(e["event"], e["message"]) for e in _stats(folder, "ecu")["events"]]
    assert ("recovered", "TCU_EngineTorqueReq") in ecu_events
    assert fault["events"] == 2


def test_a_corrupted_crc_is_rejected_by_its_receiver_and_faults_the_tcu(tmp_path) -> None:
    folder, _, (fault,) = _run(
        tmp_path, "corrupt_crc:message=PLANT_Driveline,start_s=1.0,duration_s=0.5"
    )
    assert _stats(folder, "tcu")["rx_rejected"] == {"CRC error": 50}
    reaction = fault["reaction"]
    assert reaction["fault_code"] == "PLANT_TIMEOUT" and reaction["latency_cycles"] in FAULT_LATENCY
    assert reaction["recovered"] is True


def test_a_frozen_counter_is_rejected_as_repeated(tmp_path) -> None:
    folder, _, (fault,) = _run(
        tmp_path, "freeze_counter:message=ECU_EngineStatus,start_s=1.0,duration_s=0.3"
    )
    for role in ("tcu", "plant"):
        rejected = _stats(folder, role)["rx_rejected"]
        assert (
            set(rejected) == {"repeated alive counter"} and rejected["repeated alive counter"] >= 20
        )
    assert fault["events"] == 31  # 30 frozen frames, then the counter jumps on


def test_a_30_ms_delay_of_the_tcu_inputs_still_locks_up(tmp_path) -> None:
    _, trace, (fault,) = _run(
        tmp_path, "delay:target=tcu,delay_s=0.03,start_s=1.0,duration_s=0.5", duration_s=2.5
    )
    launch = compute_metrics(trace)["launches"][0]
    assert (
        launch["lockup_time_s"] is not None and not trace.series["HIL_TruthEngine"]["Stalled"].any()
    )
    assert fault["events"] >= 4 * 50 and fault["reaction"]["tcu_state"] is None


def test_flood_and_error_frames_from_outside_at_their_rates(tmp_path) -> None:
    folder, trace, faults = _run(
        tmp_path,
        "flood:id=0x050,rate_hz=2000,start_s=1.0,duration_s=0.5",
        "error_frames:rate_hz=500,start_s=1.0,duration_s=0.2",
        duration_s=2.5,
    )
    assert [f["events"] for f in faults] == [1000, 100]  # 20 and 5 per 10 ms step
    assert compute_metrics(trace)["launches"][0]["lockup_time_s"] is not None
    for role in ("ecu", "tcu", "plant"):
        stats = _stats(folder, role)
        assert stats["rx_errors"]["error frame"] == 100
        assert stats["rx_rejected"] == {"unknown id": 1000}


@pytest.mark.parametrize(
    "fault",
    [
        'spoof:message=TCU_ClutchCmd,rate_hz=1000,signals="TcuState=1;ThrowoutPosCmd=0",start_s=1.0',
        "replay:log={log},message=ECU_EngineStatus,start_s=1.0",
    ],
)
def test_spoofed_or_replayed_frames_are_intrusions_without_authentication(tmp_path, fault) -> None:
    clean, _, _ = _run(tmp_path, duration_s=0.3, name="clean")
    text = fault.format(log=clean / "bus.log")
    sender = "TCU" if "TCU_" in text else "ECU"
    with pytest.raises(IntrusionError, match=f"^{sender}: .* this node did not send"):
        _run(tmp_path, text, duration_s=1.5)
