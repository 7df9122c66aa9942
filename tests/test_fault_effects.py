"""Each fault kind's effect on a short `hil sim` run of launch_flat, as a controls engineer
checks it: the TCU's reaction (state, latency in cycles, recovery) in metrics.json ``faults``,
what the receivers counted, what the bus log shows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from firmware_sim.tcu.params import TcuParams
from firmware_sim.values import TcuState
from hil.analysis.audit import LogAudit
from hil.analysis.auth_verdicts import read_verdicts
from hil.analysis.fault_reactions import fault_reactions, injected_gaps
from hil.analysis.report import TIMING_SIGNALS, compute_metrics, load_trace
from hil.faults import parse_fault
from hil.node.foreign import IntrusionError
from hil.node.inbox import TIMEOUT_CYCLES
from hil.protocol import Protocol
from hil.protocol.secoc import derive_keys
from hil.run.keys import RunAuth, run_auth
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

pytestmark = pytest.mark.slow

PROTOCOL = Protocol()
P = TcuParams()
TEST_AUTH = RunAuth(derive_keys(bytes(range(16))), 0x5EC0C, "test key")
"""One key and epoch for runs whose frames are compared (a fresh key per run signs differently)."""
#: An input lost for good is FAULT after the receive timeout (3 cycles) and the firmware's
#: debounce (4 steps, the first of them the timeout's): 7 lost frames (docs of TcuParams), the
#: first step of the fault counted from 0 - within one cycle, as tests/test_safe_reactions.py.
FAULT_CYCLES = TIMEOUT_CYCLES + P.input_debounce_steps - 1
FAULT_LATENCY = (FAULT_CYCLES - 1, FAULT_CYCLES)


def _run(
    tmp_path,
    *faults: str,
    duration_s: float = 3.5,
    name: str = "run",
    seed: int = 1,
    auth: RunAuth | None = None,
):
    """A `hil sim` run with `faults`; authenticated (a fresh key, or `auth`) unless told."""
    folder = tmp_path / name
    scenario = load_scenario("launch_flat", [f"run.duration_s={duration_s}"])
    simulate(scenario, folder, seed=seed, faults=[parse_fault(f) for f in faults], auth=auth)
    trace = load_trace(folder / "bus.log", PROTOCOL, verdicts=read_verdicts(folder))
    return folder, trace, fault_reactions(folder, trace.series)


@pytest.fixture(scope="module")
def unfaulted(tmp_path_factory):
    """An unfaulted 3.0 s run with `TEST_AUTH` (folder, trace) and an earlier run's log (0.3 s,
    its own fresh key): the references of the tests below."""
    tmp = tmp_path_factory.mktemp("unfaulted")
    folder, trace, _ = _run(tmp, duration_s=3.0, name="clean", auth=TEST_AUTH)
    earlier, _, _ = _run(tmp, duration_s=0.3, name="earlier")
    return folder, trace, earlier / "bus.log"


def _stats(folder, role: str) -> dict:
    return json.loads((folder / "nodes" / f"{role}.json").read_text())


def test_20_percent_loss_at_the_tcu_still_locks_up_without_a_stall(tmp_path) -> None:
    folder, trace, (fault,) = _run(tmp_path, "drop:target=tcu,rate=0.2", duration_s=4.0)
    launch = compute_metrics(trace)["launches"][0]
    assert launch["lockup_time_s"] is not None and launch["min_engine_speed_rad_s"] > 60.0
    assert not trace.series["HIL_TruthEngine"]["Stalled"].any()
    inputs = 4 * 400  # ECU_EngineStatus, PLANT_Driveline, PLANT_Vehicle, DRIVER_Input per step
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
        tmp_path, "blackout:message=ECU_EngineStatus,start_s=2.5,duration_s=1.0", duration_s=4.0
    )
    reaction = fault["reaction"]
    assert reaction["tcu_state"] == "FAULT" and reaction["fault_code"] == "ECU_TIMEOUT"
    assert FAULT_LATENCY[0] <= reaction["latency_cycles"] <= FAULT_LATENCY[1]
    assert reaction["recovered"] is True and reaction["recovery_s"] <= 0.1
    assert fault["events"] == 100  # one frame per step kept off the wire
    ecu_t = trace.series["ECU_EngineStatus"]["t_s"]
    assert not np.any((ecu_t >= 2.5) & (ecu_t < 3.5)), "nobody receives it: not even the log"
    plant = [e["message"] for e in _stats(folder, "plant")["events"] if e["event"] == "timeout"]
    assert plant == ["ECU_EngineStatus"], "the plant's fuel cut"
    # the gap is the fault's own: the log is complete otherwise (the report's audit)
    audit = LogAudit(PROTOCOL, lockstep=True, first_step=0, injected=injected_gaps(folder))
    completeness = load_trace(folder / "bus.log", PROTOCOL, audit).completeness.as_dict()
    assert completeness["log_complete"] is True and completeness["lost_frames"] == 0
    assert completeness["injected_gap_steps"] == [[250, 349]]


def test_a_lost_crank_sensor_is_limp_home_at_the_ecu_and_a_fault_at_the_tcu(tmp_path) -> None:
    _, trace, (fault,) = _run(
        tmp_path, "sensor:sensor=crank_speed,mode=lost,start_s=2.5,duration_s=0.3"
    )
    ecu = trace.series["ECU_EngineStatus"]
    blind = (ecu["t_s"] >= 2.5 + TIMEOUT_CYCLES * 0.01) & (ecu["t_s"] < 2.8)
    assert np.all(ecu["SpeedValid"][blind] == 0) and np.all(
        ecu["SpeedValid"][ecu["t_s"] < 2.5] == 1
    )
    assert ecu["EngineTorqueActual"][(ecu["t_s"] >= 2.7) & (ecu["t_s"] < 2.8)].max() < 10.0
    assert fault["events"] == 30 and not np.any(
        (trace.series["PLANT_Crank"]["t_s"] >= 2.5) & (trace.series["PLANT_Crank"]["t_s"] < 2.8)
    )
    reaction = fault["reaction"]
    assert reaction["tcu_state"] == "FAULT" and reaction["fault_code"] == "ECU_TIMEOUT"
    assert reaction["latency_cycles"] <= FAULT_CYCLES + 1 and reaction["recovered"] is True


def test_a_stuck_actuator_is_a_tracking_fault(tmp_path) -> None:
    _, trace, (fault,) = _run(tmp_path, "actuator:mode=stuck,value=0.0,start_s=2.5")
    reaction = fault["reaction"]
    assert reaction["tcu_state"] == "FAULT" and reaction["fault_code"] == "ACTUATOR_TRACKING"
    # the plant's step k integrates up to its sample k: the bearing stops following in the
    # cycle before; the monitor then waits tracking_time_s (as tests/test_safe_reactions.py)
    tracking_cycles = round(P.tracking_time_s / 0.01)
    assert tracking_cycles - 1 <= reaction["latency_cycles"] <= tracking_cycles + 4
    assert not trace.series["HIL_TruthEngine"]["Stalled"].any()
    drv = trace.series["PLANT_Driveline"]
    assert drv["ThrowoutPosMeas"][drv["t_s"] > 2.7].max() < 0.1, "the bearing went to 0 mm"


def test_a_stuck_bearing_sensor_signal_in_the_plants_stack_is_a_tracking_fault(tmp_path) -> None:
    _, trace, (fault,) = _run(
        tmp_path, "stuck_signal:signal=PLANT_Driveline.ThrowoutPosMeas,value=2.0,start_s=2.5"
    )
    drv = trace.series["PLANT_Driveline"]
    assert np.all(drv["ThrowoutPosMeas"][drv["t_s"] >= 2.5] == 2.0)
    assert np.all(drv["ThrowoutPosMeas"][drv["t_s"] < 2.5] != 2.0)
    assert fault["reaction"]["fault_code"] == "ACTUATOR_TRACKING"


def test_the_ecu_killed_mid_launch_puts_the_tcu_in_its_safe_state(tmp_path) -> None:
    folder, trace, (fault,) = _run(tmp_path, "kill:node=ecu,start_s=2.7")
    assert trace.series["ECU_EngineStatus"]["t_s"].max() < 2.7, "the ECU went on sending"
    reaction = fault["reaction"]
    assert reaction["tcu_state"] == "FAULT" and reaction["fault_code"] == "ECU_TIMEOUT"
    assert reaction["latency_cycles"] <= FAULT_CYCLES and reaction["recovered"] is False
    cmd = trace.series["TCU_ClutchCmd"]
    late = cmd["t_s"] > 2.7 + 0.01 * FAULT_CYCLES
    assert np.all(cmd["TcuState"][late] == TcuState.FAULT) and np.all(
        cmd["ThrowoutPosCmd"][late] == 0.0
    )
    assert _stats(folder, "ecu")["steps"] == 270


def test_a_restarted_tcu_is_a_fresh_instance_after_its_downtime(tmp_path) -> None:
    folder, trace, (fault,) = _run(tmp_path, "restart:node=tcu,start_s=2.5,duration_s=0.5")
    cmd = trace.series["TCU_ClutchCmd"]
    t = cmd["t_s"]
    assert not np.any((t >= 2.5) & (t < 3.0)) and t.max() == pytest.approx(3.49)
    raw = [json.loads(x) for x in (folder / "faults.jsonl").read_text().splitlines()]
    assert [e["event"] for e in raw] == ["down", "started again (a fresh instance)"]
    assert [e["step"] for e in raw] == [250, 300]
    assert _stats(folder, "tcu")["steps"] == 250 and _stats(folder, "tcu.2")["steps"] == 50
    # it holds its role's keys and joins at its restart's step: it rejects no real frame
    assert _stats(folder, "tcu.2")["rx_rejected"] == {}
    # the fresh TCU boots: FAULT until it has every input (as at the start of a run), then
    # out of it; the ECU and the plant resynchronise to its new alive counters
    after = cmd["TcuState"][t >= 3.0]
    assert after[0] == TcuState.FAULT and np.all(after[(t[t >= 3.0] >= 3.1)] != TcuState.FAULT)
    ecu_events = [(e["event"], e["message"]) for e in _stats(folder, "ecu")["events"]]
    assert ("recovered", "TCU_EngineTorqueReq") in ecu_events
    assert fault["events"] == 2


@pytest.mark.parametrize(("start_s", "duration_s"), [(2.0, 0.2), (2.5, 0.5)])
def test_a_restarted_sender_leaves_no_lost_frames_in_the_log(tmp_path, start_s, duration_s):
    """The log is complete but for the downtime: the fresh instance's alive counters from 0
    are a new sequence, not lost frames (whatever the counter its predecessor had reached)."""
    fault = f"restart:node=tcu,start_s={start_s},duration_s={duration_s}"
    folder, _, _ = _run(tmp_path, fault, duration_s=start_s + duration_s + 0.2)
    audit = LogAudit(PROTOCOL, lockstep=True, first_step=0, injected=injected_gaps(folder))
    completeness = load_trace(folder / "bus.log", PROTOCOL, audit).completeness.as_dict()
    assert completeness["log_complete"] is True and completeness["lost_frames"] == 0
    down = round(start_s / 0.01), round((start_s + duration_s) / 0.01) - 1
    assert completeness["injected_gap_steps"] == [list(down)]


def test_a_corrupted_crc_is_rejected_by_its_receiver_and_faults_the_tcu(tmp_path) -> None:
    folder, _, (fault,) = _run(
        tmp_path, "corrupt_crc:message=PLANT_Driveline,start_s=2.5,duration_s=0.5"
    )
    # the faulted frame is the sender's own (authentic): E2E rejects it, never SecOC; its crypto
    # PDU, sent right after it, then has no frame left to authenticate
    assert _stats(folder, "tcu")["rx_rejected"] == {
        "CRC error": 50,
        "crypto PDU without its authentic frame": 50,
    }
    reaction = fault["reaction"]
    assert reaction["fault_code"] == "PLANT_TIMEOUT" and reaction["latency_cycles"] in FAULT_LATENCY
    assert reaction["recovered"] is True


def test_a_frozen_counter_is_rejected_as_repeated(tmp_path) -> None:
    folder, _, (fault,) = _run(
        tmp_path, "freeze_counter:message=ECU_EngineStatus,start_s=2.5,duration_s=0.3"
    )
    for role in ("tcu", "plant"):
        rejected = _stats(folder, role)["rx_rejected"]
        assert (
            set(rejected) == {"repeated alive counter"} and rejected["repeated alive counter"] >= 20
        )
    assert fault["events"] == 31  # 30 frozen frames, then the counter jumps on


def test_a_30_ms_delay_of_the_tcu_inputs_still_locks_up(tmp_path) -> None:
    _, trace, (fault,) = _run(
        tmp_path, "delay:target=tcu,delay_s=0.03,start_s=2.5,duration_s=0.5", duration_s=4.0
    )
    launch = compute_metrics(trace)["launches"][0]
    assert (
        launch["lockup_time_s"] is not None and not trace.series["HIL_TruthEngine"]["Stalled"].any()
    )
    assert fault["events"] >= 4 * 50 and fault["reaction"]["tcu_state"] is None


def test_a_delayed_secured_message_is_delayed_with_its_crypto_pdu(tmp_path, unfaulted) -> None:
    """ECU_EngineStatus is a secured I-PDU collection: its crypto PDU (ECU_EngineStatusAuth)
    is held and let out with it, so the TCU authenticates every delayed frame (one held
    without its crypto PDU would be rejected: `mac` or `crypto PDU without its authentic
    frame`); the TCU's torque request then follows the delayed engine status."""
    folder, trace, (fault,) = _run(
        tmp_path,
        "delay:target=tcu,message=ECU_EngineStatus,delay_s=0.03,start_s=2.5,duration_s=0.4",
        duration_s=3.0,
    )
    # one event per frame of the message (its crypto PDU with it): 50 held, the last 3 lost
    events = [json.loads(x) for x in (folder / "faults.jsonl").read_text().splitlines()]
    assert {e["frame"]["id"] for e in events} == {PROTOCOL.spec("ECU_EngineStatus").frame_id}
    assert sum("lost" not in e for e in events) == 40 and sum("lost" in e for e in events) == 3
    assert fault["events"] == 43
    stats = _stats(folder, "tcu")
    assert not {"mac", "freshness", "crypto PDU without its authentic frame"} & set(
        stats["rx_rejected"]
    ), stats["rx_rejected"]
    # the TCU acts on the delayed frames: its request differs from the unfaulted run's from
    # the delay's start on, never before
    req, req0 = (t.series["TCU_EngineTorqueReq"] for t in (trace, unfaulted[1]))
    differs = req["t_s"][req["TorqueRequest"] != req0["TorqueRequest"]]
    assert differs.size and differs.min() >= 2.5


def test_flood_and_error_frames_from_outside_at_their_rates(tmp_path) -> None:
    folder, trace, faults = _run(
        tmp_path,
        "flood:id=0x050,rate_hz=2000,start_s=2.5,duration_s=0.5",
        "error_frames:rate_hz=500,start_s=2.5,duration_s=0.2",
        duration_s=4.0,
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
        'spoof:message=TCU_ClutchCmd,rate_hz=1000,signals="TcuState=1;ThrowoutPosCmd=0",start_s=2.5',
        "replay:log={log},message=ECU_EngineStatus,start_s=2.5",
    ],
)
def test_spoofed_or_replayed_frames_are_intrusions_without_authentication(tmp_path, fault) -> None:
    """``--no-auth`` (E2E only): a frame of a node's own id that it did not send may be
    accepted by the others, so the node that sees it stops the run (`hil.node.foreign`)."""
    off = run_auth(no_auth=True)
    clean, _, _ = _run(tmp_path, duration_s=0.3, name="clean", auth=off)
    text = fault.format(log=clean / "bus.log")
    sender = "TCU" if "TCU_" in text else "ECU"
    with pytest.raises(IntrusionError, match=f"^{sender}: .* this node did not send"):
        _run(tmp_path, text, duration_s=3.0, auth=off)


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        (
            'spoof:message=TCU_ClutchCmd,rate_hz=1000,signals="TcuState=1;ThrowoutPosCmd=10",'
            "start_s=2.5",
            "TCU_ClutchCmd",
        ),
        ("replay:log={log},message=TCU_ClutchCmd,start_s=2.5", "TCU_ClutchCmd"),
        ("replay:log={log},message=ECU_EngineStatus,rate_hz=300,start_s=2.5", "ECU_EngineStatus"),
    ],
)
def test_spoofed_or_replayed_frames_are_rejected_with_authentication(
    tmp_path, unfaulted, fault, message
) -> None:
    """SecOC on (the default): the attacker holds no key, so every forged or replayed frame
    is rejected (``mac`` or ``freshness``) by every receiver, once; the real sender is never
    rejected; the TCU's commands are those of the unattacked run (the same key and seed)."""
    clean, clean_trace, earlier = unfaulted
    text = fault.format(log=earlier)  # another run's key
    folder, trace, (attack,) = _run(tmp_path, text, duration_s=3.0, auth=TEST_AUTH)
    forged = attack["events"]
    assert forged >= 50, attack  # at least one frame per step from 2.5 s on
    receivers = [r for r in ("ecu", "tcu", "plant") if message in PROTOCOL.received_by(r.upper())]
    for role in receivers:
        stats = _stats(folder, role)
        rejected = stats["rx_rejected"]
        assert set(rejected) <= {"mac", "freshness"} and sum(rejected.values()) == forged, (
            role,
            rejected,
            forged,
        )
        assert stats["rx_lost"] == 0 and stats["rx_accepted"] == _stats(clean, role)["rx_accepted"]
    # the authentic frames (bus.auth) of every message, the attacked one included: unchanged
    assert set(trace.series) == set(clean_trace.series)
    for name, series in clean_trace.series.items():
        for signal, values in series.items():
            if (name, signal) in TIMING_SIGNALS:  # the TCU's measured step time
                continue
            assert np.array_equal(trace.series[name][signal], values, equal_nan=True), (
                name,
                signal,
            )
