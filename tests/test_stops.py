"""metrics.json ``stops`` (where the car stands before a launch request: the clutch's torque
outside and during learning, breakaway of the held wheel, engine speed, learning time), the
first-grip figures per launch, the TCU's drag reactions and the campaign checks on them."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from hil.analysis.report import compute_metrics, load_trace, write_report
from hil.analysis.standstill import StandstillSignals, drag_onset, stop_bounds, stop_metrics
from hil.campaign.checks import evaluate, parse_checks
from hil.faults import parse_fault
from hil.protocol import Protocol
from hil.run.keys import run_auth
from hil.run.sim import simulate
from hil.runfolder.dbc import DBC_FILE
from hil.scenario.load import load_scenario

OLD_DBC = Path(__file__).parent / "data" / "clutch_hil_1.5.dbc"
DT = 0.01
LEARNING, IDLE = 6, 0
WAIT, LAUNCH, BRAKE, STANDSTILL = 0, 1, 2, 3


def _signals(phase, torque=None, state=None, wheel=None, position=None, held=None, **kw):
    n = len(phase)
    phase = np.asarray(phase, dtype=float)
    return StandstillSignals(
        dt_s=DT,
        t_s=np.arange(n) * DT,
        launch_request=(phase == LAUNCH).astype(float),
        clutch_torque_nm=np.asarray(torque if torque is not None else np.zeros(n), dtype=float),
        engine_speed_rad_s=np.linspace(84.0, 80.0, n),
        wheel_speed_rad_s=np.asarray(wheel, dtype=float) if wheel is not None else np.zeros(n),
        tcu_state=np.asarray(state, dtype=float) if state is not None else np.zeros(n),
        driver_phase=None if kw.get("no_phase") else phase,
        wheel_held=np.asarray(held, dtype=float) if held is not None else np.ones(n),
        position_m=np.asarray(position, dtype=float) if position is not None else np.zeros(n),
    )


def test_a_stop_runs_from_the_start_or_the_standstill_to_the_launch_request() -> None:
    phase = [WAIT] * 5 + [LAUNCH] * 5 + [BRAKE] * 2 + [STANDSTILL] * 4 + [LAUNCH] * 3
    sig = _signals(phase)
    assert stop_bounds(sig) == [(0, 5), (12, 16)]
    stops = stop_metrics(sig)
    assert [(s.start_s, s.end_s, s.launch_index) for s in stops] == [
        (0.0, 0.05, 0),
        (0.12, 0.16, 1),
    ]
    assert stops[1].min_engine_speed_rad_s == pytest.approx(sig.engine_speed_rad_s[15])
    # without the driver's phase (protocol 1.5): from where the wheel stands after a launch
    wheel = [0.0] * 10 + [2.0, 1.0, 0.5, 0.0, 0.0, 0.0] + [1.0] * 3
    assert stop_bounds(_signals(phase, wheel=wheel, no_phase=True)) == [(0, 5), (13, 16)]
    # a run that ends standing: the stop ends with the run, before no launch
    (last,) = stop_metrics(_signals([WAIT] * 4))
    assert (last.end_s, last.launch_index) == (pytest.approx(0.04), None)


def test_learning_torque_counts_apart_and_the_state_acts_on_the_next_step() -> None:
    # the TCU learns in steps 2-5: its command acts on the truth of steps 3-6
    state = [IDLE] * 2 + [LEARNING] * 4 + [IDLE] * 4 + [LAUNCH]
    torque = [0.0, 0.0, 1.0, 8.0, 20.0, 25.0, 12.0, 3.0, 0.0, 0.0, 40.0]
    (stop,) = stop_metrics(_signals([WAIT] * 10 + [LAUNCH], torque, state))
    assert stop.standstill_clutch_torque_max_nm == pytest.approx(3.0)
    assert stop.standstill_learning_clutch_torque_max_nm == pytest.approx(25.0)
    assert stop.learning_s == pytest.approx(0.04) and stop.learning_durations_s == [0.04]
    no_learning = stop_metrics(_signals([WAIT] * 3 + [LAUNCH]))[0]
    assert math.isnan(no_learning.standstill_learning_clutch_torque_max_nm)
    assert no_learning.learning_s == 0.0 and no_learning.learning_durations_s == []
    # drag: the first step over 5 Nm standing outside learning
    sig = _signals([WAIT] * 10 + [LAUNCH], torque, state)
    assert drag_onset(sig, 0, 10) is None
    dragging = _signals([WAIT] * 10 + [LAUNCH], [0.0] * 8 + [6.0, 7.0, 50.0], state)
    assert drag_onset(dragging, 0, 10) == 8 and drag_onset(dragging, 0, 7) is None


@pytest.mark.parametrize(
    ("wheel", "position_mm", "broke"),
    [
        (0.0, 0.0, False),
        (0.04, 1.0, False),  # creeping below 0.05 rad/s, 1 mm (one step of TruePosition)
        (0.06, 0.0, True),
        (-0.06, 0.0, True),  # rolling back
        (0.0, 2.0, True),
    ],
)
def test_a_held_wheel_that_moves_before_the_request_broke_away(wheel, position_mm, broke) -> None:
    n = 8
    w = np.zeros(n)
    w[5] = wheel
    pos = np.zeros(n)
    pos[6:] = position_mm * 1e-3
    held = np.ones(n)
    held[0] = 0.0  # the wheel is held from step 1 (the plant's first frame)
    (stop,) = stop_metrics(_signals([WAIT] * (n - 1) + [LAUNCH], wheel=w, position=pos, held=held))
    assert stop.standstill_breakaway is broke
    assert stop.wheel_speed_max_rad_s == pytest.approx(abs(wheel))
    assert stop.position_change_mm == pytest.approx(position_mm)


# --- on hil sim runs (in-process bus) ---------------------------------------------------------


def _sim(folder: Path, name: str, overrides: list[str], faults: tuple[str, ...] = ()) -> dict:
    simulate(
        load_scenario(name, overrides),
        folder,
        seed=1,
        faults=[parse_fault(f) for f in faults],
        auth=run_auth(no_auth=True),
    )
    return write_report(folder)


@pytest.fixture(scope="module")
def flat(tmp_path_factory) -> tuple[Path, dict]:
    """launch_flat to just after its lock-up (3.44 s)."""
    folder = tmp_path_factory.mktemp("flat")
    return folder, _sim(folder, "launch_flat", ["run.duration_s=3.6"])


@pytest.mark.slow
def test_launch_flat_has_one_stop_before_its_request_with_the_learning_apart(flat) -> None:
    _, m = flat
    (stop,) = m["stops"]
    assert (stop["start_s"], stop["end_s"], stop["launch_index"]) == (0.0, 2.0, 0)
    assert 0.0 < stop["learning_s"] <= 1.2 and stop["learning_durations_s"] == [stop["learning_s"]]
    # the learning grips (up to 30 Nm with the brake held): apart from the standstill's torque
    assert 5.0 < stop["standstill_learning_clutch_torque_max_nm"] <= 30.0
    assert stop["standstill_clutch_torque_max_nm"] < 5.0
    assert stop["standstill_breakaway"] is False and stop["position_change_mm"] == 0.0
    assert stop["min_engine_speed_rad_s"] >= 0.9 * 83.8
    top = {k: m[k] for k in ("standstill_clutch_torque_max_nm", "standstill_breakaway")}
    assert top == {k: stop[k] for k in top}
    assert m["learning_duration_max_s"] == stop["learning_s"]
    assert m["reactions"] == []
    # the first grip's figures, from TCU_LearnStatus and HIL_TruthVehicle, per launch and on top
    (launch,) = m["launches"]
    assert 2.0 < launch["first_grip_time_s"] < launch["lockup_time_s"]
    for key in ("kiss_error_at_first_grip_mm", "friction_scale_error_at_first_grip"):
        assert isinstance(launch[key], float) and m[key] == launch[key]
    assert abs(launch["kiss_error_at_first_grip_mm"]) < 0.05
    assert abs(launch["friction_scale_error"]) < 0.05
    assert m["kiss_error_at_first_grip_max_mm"] == abs(launch["kiss_error_at_first_grip_mm"])
    assert m["friction_scale_error_max"] == abs(launch["friction_scale_error"])


@pytest.mark.slow
def test_repeated_launches_have_a_stop_before_every_launch(tmp_path) -> None:
    m = _sim(tmp_path, "repeated_launches", ["run.duration_s=9.0"])
    requests = [x["request_time_s"] for x in m["launches"]]
    assert len(requests) == 2
    stops = m["stops"]
    assert [s["end_s"] for s in stops] == requests
    assert [s["launch_index"] for s in stops] == [0, 1]
    assert stops[0]["start_s"] == 0.0
    assert stops[1]["start_s"] > requests[0] and stops[1]["end_s"] - stops[1]["start_s"] == (
        pytest.approx(1.5)  # the driver's standstill_s
    )
    assert all(s["learning_s"] > 0.0 for s in stops)
    assert m["standstill_breakaway"] is False


@pytest.mark.slow
def test_a_kiss_shift_at_standstill_is_drag_that_the_tcu_reacts_to(tmp_path) -> None:
    """The TCU waits after its learning 0.3 mm below its kiss point (3.89 mm); the shift moves
    the true kiss point to 3.2 mm at 1.5 s: drag at once."""
    fault = "kiss_shift:delta_mm=-1.0,start_s=1.5"
    m = _sim(tmp_path, "launch_flat", ["run.duration_s=2.3"], (fault,))
    (drag,) = [r for r in m["reactions"] if r["node"] == "tcu"]
    assert drag["reaction"] == "drag: clutch opened, re-learn"
    assert drag["torque_over_5nm_t_s"] == 1.5
    assert 0.0 <= drag["latency_s"] <= 0.2
    assert drag["latency_s"] == pytest.approx(drag["t_s"] - drag["torque_over_5nm_t_s"])
    assert 0.0 <= drag["bearing_open_after_s"] <= 0.3
    assert drag["recovered_t_s"] > drag["t_s"]
    (stop,) = m["stops"]
    assert stop["standstill_clutch_torque_max_nm"] > 5.0  # the drag, before the reaction
    assert m["standstill_clutch_torque_max_nm"] == stop["standstill_clutch_torque_max_nm"]
    assert stop["learning_durations_s"][0] <= 1.2 and len(stop["learning_durations_s"]) == 2
    (record,) = m["faults"]
    reaction = record["reaction"]
    assert (reaction["tcu_state"], reaction["fault_code"]) == ("FAULT", "DRAG")
    assert reaction["reference_s"] == 1.5 and reaction["latency_cycles"] == round(
        drag["latency_s"] / 0.01
    )
    checks = parse_checks(
        [
            {"safe_state_within_s": 0.2, "state": "FAULT", "code": "DRAG"},
            {"metric": "standstill_clutch_torque_max_nm", "max": 5.0},
            "no_breakaway",
        ],
        "test",
    )
    results = {r.name: r for r in evaluate(checks, {"metrics": m})}
    assert results["safe_state_within_s=0.2"].passed, results["safe_state_within_s=0.2"]
    assert "from drag" in results["safe_state_within_s=0.2"].reason
    assert not results["standstill_clutch_torque_max_nm <= 5"].passed
    assert results["no_breakaway"].passed
    wrong = parse_checks([{"safe_state_within_s": 0.2, "code": "ECU_TIMEOUT"}], "test")
    assert not evaluate(wrong, {"metrics": m})[1].passed


@pytest.mark.slow
def test_without_learn_status_the_figures_are_null_not_a_crash(flat, tmp_path) -> None:
    folder, _ = flat
    trace = load_trace(folder / "bus.log", Protocol())
    for name in ("TCU_LearnStatus", "HIL_TruthVehicle"):
        del trace.series[name]
    m = compute_metrics(trace)
    (launch,) = m["launches"]
    for key in (
        "kiss_error_at_first_grip_mm",
        "friction_scale_error",
        "friction_scale_at_first_grip",
    ):
        assert math.isnan(launch[key])
    assert m["kiss_error_at_first_grip_max_mm"] is None and m["friction_scale_error_max"] is None
    (stop,) = m["stops"]  # from the launch request and the wheel speed alone
    assert (stop["start_s"], stop["end_s"]) == (0.0, 2.0)
    # a folder of protocol 1.5 (its DBC, neither message in the log): metrics.json is written
    old = tmp_path / "old"
    shutil.copytree(folder, old)
    lines = (old / "bus.log").read_text().splitlines()
    kept = [x for x in lines if x.split()[2].split("#")[0] not in ("402", "7F3")]
    (old / "bus.log").write_text("\n".join(kept) + "\n")
    shutil.copyfile(OLD_DBC, old / DBC_FILE)
    m = write_report(old)
    assert m["protocol"] == "clutch-hil 1.5"
    assert m["launches"][0]["kiss_error_at_first_grip_mm"] is None
    assert m["friction_scale_error_at_first_grip_max"] is None
    json.loads((old / "metrics.json").read_text())  # strict JSON
    assert len(m["stops"]) == 1
