"""Launch quality measured as an audit would: `hil sim` runs, their bus logs decoded with the DBC.

- (10)-(12) on what the TCU sends: every logged TorqueRequest of an active request (mode not
  NONE) within [-73, 320] Nm and within 20 Nm of the one before;
- the clutch-torque estimate (16b) against HIL_Truth.TrueClutchTorque while the clutch slips,
  the first grip included: RMS <= 2.5 Nm, max <= 8 Nm, the cross-correlation's peak at lag 0;
- identification from the first slot: the first slot of a launch updates the kiss-point, and on
  the hill its estimate is within 0.05 mm of the truth;
- comfort without losing time: max jerk <= 10 m/s^3, engagement <= 1.5 s flat, <= 1.8 s on
  the 8 % hill.

Measured with the defaults (launch_flat seed 1, launch_uphill seed 2): the largest request step
19.9 Nm, estimate RMS 1.6 / 1.6 Nm, max 4.1 / 4.7 Nm, lag 0; first-slot kiss-point error
+0.002 / -0.006 mm. Seeds 1-10 of both: `hil bench --only launch_quality` (`make bench`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from firmware_sim.values import LearnState
from hil.analysis.metrics import REQUEST_LIMITS_NM, REQUEST_STEP_MAX_NM, estimate_error
from hil.analysis.report import Trace, load_trace, write_report
from hil.protocol import Protocol
from hil.protocol.values import ClutchState
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

pytestmark = pytest.mark.slow

RUNS = {"launch_flat": 1, "launch_uphill": 2, "repeated_launches": 3}
ESTIMATE_RMS_MAX_NM = 2.5
ESTIMATE_MAX_NM = 8.0
FIRST_SLOT_ERROR_MAX_MM = 0.05


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[Path, Trace]]:
    out = {}
    protocol = Protocol()
    for name, seed in RUNS.items():
        folder = tmp_path_factory.mktemp(name)
        simulate(load_scenario(name), folder, seed=seed)
        out[name] = (folder, load_trace(folder / "bus.log", protocol))
    return out


def _on_truth_base(trace: Trace, message: str, signal: str) -> np.ndarray:
    t = trace.series["HIL_Truth"]["t_s"]
    ts, values = trace.get(message, signal)
    idx = np.searchsorted(ts, t + 1e-9, side="right") - 1
    assert np.all(idx >= 0), f"{message} starts after HIL_Truth"
    return values[idx]


@pytest.mark.parametrize("name", list(RUNS))
def test_every_sent_torque_request_keeps_eq10_and_eq12(runs, name):
    _, trace = runs[name]
    _, req = trace.get("TCU_EngineTorqueReq", "TorqueRequest")
    _, mode = trace.get("TCU_EngineTorqueReq", "RequestMode")
    active = mode != 0
    assert active.sum() > 100, "the launches ran with a torque request"
    lo, hi = REQUEST_LIMITS_NM
    assert np.all((req[active] >= lo - 1e-6) & (req[active] <= hi + 1e-6))
    both = active[1:] & active[:-1]
    steps = np.abs(np.diff(req))[both]
    worst = int(np.argmax(steps))
    assert steps[worst] <= REQUEST_STEP_MAX_NM + 1e-6, (
        f"{name}: request step {steps[worst]:.1f} Nm (limit {REQUEST_STEP_MAX_NM} Nm)"
    )
    # The report measures the same (metrics.json).
    metrics = write_report(runs[name][0])
    assert metrics["torque_request_step_violations"] == 0
    assert metrics["torque_request_bound_violations"] == 0
    assert metrics["torque_request_step_max_nm"] == pytest.approx(float(steps.max()))


@pytest.mark.parametrize("name", ["launch_flat", "launch_uphill"])
def test_clutch_torque_estimate_is_at_the_noise_floor_without_lag(runs, name):
    folder, trace = runs[name]
    truth = trace.series["HIL_Truth"]
    est = _on_truth_base(trace, "TCU_ControlStatus", "ClutchTorqueEstimate")
    slipping = truth["ClutchState"] == int(ClutchState.SLIPPING)
    err = (est - truth["TrueClutchTorque"])[slipping]
    rms, peak = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    report = f"{name}: estimate in slip RMS {rms:.2f} Nm, max {peak:.1f} Nm ({err.size} samples)"
    print(report)
    assert err.size > 80, report
    assert rms <= ESTIMATE_RMS_MAX_NM and peak <= ESTIMATE_MAX_NM, report
    # The first grip is in: the first slipping samples are within the max too.
    first = np.flatnonzero(slipping)[:10]
    assert np.all(np.abs(est[first] - truth["TrueClutchTorque"][first]) <= ESTIMATE_MAX_NM)
    figures = estimate_error(est, truth["TrueClutchTorque"], slipping)
    assert figures is not None and figures.lag_steps == 0, report
    # A 2-step delay of the same estimate is seen as one (the measure can fail).
    late = np.r_[est[:2], est[:-2]]
    assert estimate_error(late, truth["TrueClutchTorque"], slipping).lag_steps == 2
    # The report shows estimate against truth: metrics and the figure.
    metrics = write_report(folder)
    assert metrics["estimate_rms_nm"] == pytest.approx(rms)
    assert metrics["estimate_max_nm"] == pytest.approx(peak)
    assert metrics["estimate_lag_steps"] == 0
    assert "estimate.png" in metrics["figures"] and (folder / "estimate.png").stat().st_size > 0


@pytest.mark.parametrize("name", ["launch_flat", "launch_uphill"])
def test_the_launch_starts_on_a_learned_kiss_point(runs, name):
    """The TCU starts 0.3 mm off (4.5 mm, true 4.2): the standstill learning corrects it
    before the launch request, and the first identification slot of the launch keeps it."""
    _, trace = runs[name]
    t, used = trace.get("TCU_LearnStatus", "KissPointUsed")
    _, state = trace.get("TCU_LearnStatus", "LearnState")
    request = float(
        trace.get("DRIVER_Input", "LaunchRequest")[0][
            np.flatnonzero(trace.get("DRIVER_Input", "LaunchRequest")[1] > 0)[0]
        ]
    )
    true = float(np.interp(request, *trace.get("HIL_Truth", "TrueKissPoint")))
    before = np.flatnonzero(t <= request)[-1]
    report = f"{name}: kiss point used at the request {used[before]:.3f} mm, true {true:.3f} mm"
    print(report)
    assert abs(used[0] - true) > 0.2, "the TCU starts off"
    assert LearnState(int(state[before])) is LearnState.LEARNED, report
    assert abs(used[before] - true) < FIRST_SLOT_ERROR_MAX_MM, report
    ts, slots = trace.get("TCU_IdentStatus", "SlotCounter")
    _, estimate = trace.get("TCU_IdentStatus", "KissPointEstimate")
    first = int(np.flatnonzero(slots > 0)[0])
    assert abs(estimate[first] - true) < FIRST_SLOT_ERROR_MAX_MM, f"first slot {estimate[first]}"


@pytest.mark.parametrize(
    ("name", "engagement_max_s"), [("launch_flat", 1.5), ("launch_uphill", 1.8)]
)
def test_comfort_without_losing_time(runs, name, engagement_max_s):
    """Max jerk (launch to lock-up + 1 s) <= 10 m/s^3 and the engagement within its goal, no
    stall, from the bus log (seeds 1-10: the launch_quality section of `make bench`)."""
    metrics = write_report(runs[name][0])
    launch = metrics["launches"][0]
    report = (
        f"{name}: engagement {launch['engagement_time_s']:.2f} s, max jerk "
        f"{launch['max_jerk_m_s3']:.1f} m/s^3, slip accel at lock-up "
        f"{launch['slip_accel_at_lockup_rad_s2']:+.0f} rad/s^2"
    )
    print(report)
    assert launch["engagement_time_s"] <= engagement_max_s, report
    assert launch["max_jerk_m_s3"] <= 10.0, report
    assert metrics["stalled"] is False and abs(launch["slip_accel_at_lockup_rad_s2"]) < 40.0
