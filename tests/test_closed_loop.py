"""Closed loop (plant + ECU firmware + TCU firmware in the rig's lockstep order, no CAN).

The three shipped scenarios, seeded. Figures measured with the defaults (seeds 1-6 of each
scenario, 42 launches): engagement time 1.41-1.69 s, minimum engine speed 83.6 rad/s (the
engine never drops below idle), slip acceleration at lock-up |d slip/dt| 9 rad/s^2 on average
and 22 rad/s^2 at most (the open-loop ramp of `hil.run.openloop` locks at about 550 rad/s^2),
vehicle jerk at most 9.0 m/s^3, kiss-point error after each launch at most 0.014 mm (the TCU
starts 0.3 mm off), no roll-back on the 8 % hill start. The bounds asserted below leave
margin for other seeds; run with -s to see the figures of these runs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from firmware_sim.tcu.io import FaultCode, QpStatus, TcuState, TorqueRequestMode
from firmware_sim.tcu.params import TcuParams
from hil.node.inbox import Rx
from hil.node.wiring import sensor_frames, tcu_inputs
from hil.plant.plant import Plant
from hil.protocol.messages import EcuEngineStatus
from hil.run.closedloop import ClosedLoopTrace, launch_metrics, run_closed_loop
from hil.scenario.load import load_scenario

pytestmark = pytest.mark.slow

P = TcuParams()
RUNS = [
    ("launch_flat", 1),
    ("launch_flat", 11),
    ("launch_uphill", 2),
    ("launch_uphill", 12),
    ("repeated_launches", 3),
]
ENGAGEMENT_WINDOW_S = (0.8, 2.5)
SLIP_ACCEL_MAX_RAD_S2 = 40.0
JERK_MAX_M_S3 = 25.0
KISS_ERROR_FIRST_LAUNCH_MM = 0.1
KISS_ERROR_TRACKING_MM = 0.05  # the true kiss-point drifts by 0.05 mm per engagement
ROLLBACK_MAX_M = 0.01
MPC_STATES = (TcuState.LAUNCH, TcuState.LOCKUP)


@pytest.fixture(scope="module")
def traces() -> dict[tuple[str, int], ClosedLoopTrace]:
    return {(name, seed): run_closed_loop(load_scenario(name), seed=seed) for name, seed in RUNS}


def _ids(run):
    return f"{run[0]}-{run[1]}"


def _figures(trace: ClosedLoopTrace) -> str:
    rows = [
        f"{trace.scenario} seed {trace.seed}: min engine speed {trace.min_engine_speed_rad_s:.1f} "
        f"rad/s, TCU step p50 {trace.timing.p50_us:.0f} us, p99 {trace.timing.p99_us:.0f} us"
    ]
    for m in launch_metrics(trace):
        rows.append(
            f"  launch {m.index}: engagement {m.engagement_time_s:.2f} s, min w_e "
            f"{m.min_engine_speed_rad_s:.1f} rad/s, slip accel at lock-up "
            f"{m.slip_accel_at_lockup_rad_s2:+.1f} rad/s^2, max jerk {m.max_jerk_m_s3:.1f} m/s^3, "
            f"clutch energy {m.clutch_energy_j / 1e3:.2f} kJ, kiss-point error "
            f"{m.kisspoint_error_mm:+.3f} mm, ident slots {m.ident_slots} (max "
            f"{m.ident_iterations_max} it), min position {m.min_position_m * 100:.1f} cm"
        )
    return "\n".join(rows)


@pytest.mark.parametrize("run", RUNS, ids=_ids)
def test_launches_lock_up_without_stall_in_time_and_without_lurch(traces, run):
    trace = traces[run]
    print("\n" + _figures(trace))
    assert not trace.stalled, f"stalled at {trace.first_stall_time_s} s"
    assert trace.min_engine_speed_rad_s > 60.0, trace.min_engine_speed_rad_s
    assert np.min(trace.true_engine_speed_rad_s) > 60.0
    metrics = launch_metrics(trace)
    expected = load_scenario(run[0]).driver.n_launches
    assert len(metrics) == expected
    for m in metrics:
        assert m.locked, f"launch {m.index} never locked"
        lo, hi = ENGAGEMENT_WINDOW_S
        assert lo <= m.engagement_time_s <= hi, f"launch {m.index}: {m.engagement_time_s:.2f} s"
        assert abs(m.slip_accel_at_lockup_rad_s2) < SLIP_ACCEL_MAX_RAD_S2, (
            f"launch {m.index}: lurch, slip rate {m.slip_accel_at_lockup_rad_s2:.1f} rad/s^2 "
            "at lock-up"
        )
        assert m.max_jerk_m_s3 < JERK_MAX_M_S3, f"launch {m.index}: jerk {m.max_jerk_m_s3:.1f}"
    # The TCU itself saw the lock-up: ENGAGED within 0.2 s of the plant's lock-up.
    for m in metrics:
        k = round(m.lockup_time_s / trace.dt_s)
        assert TcuState.ENGAGED in trace.state[k : k + round(0.2 / trace.dt_s)]


@pytest.mark.parametrize("run", RUNS, ids=_ids)
def test_mpc_respects_every_hard_constraint_at_every_step(traces, run):
    """(10)-(12) on the MPC's moves, OPTIMAL at every step, and the move realised: the ECU's
    actual torque one step later equals the MPC's engine-torque move (delay and lag
    compensated), so the constraints hold on the engine itself."""
    trace = traces[run]
    mpc = np.isin(trace.state, MPC_STATES)
    assert mpc.sum() > 100
    assert np.all(trace.qp_status[mpc] == QpStatus.OPTIMAL), "no QP fallback in a launch"
    te_star = trace.engine_torque_setpoint_nm[mpc]
    tfc_star = trace.clutch_torque_setpoint_nm[mpc]
    tol = 1e-6
    assert np.all((te_star >= -73.0 - tol) & (te_star <= 320.0 + tol))
    assert np.all((tfc_star >= 0.0 - tol) & (tfc_star <= 425.0 + tol))
    rate = np.abs(te_star - trace.engine_torque_nm[mpc])
    assert np.max(rate) <= 20.0 + tol, f"engine-torque move of {np.max(rate):.3f} Nm per step"
    req = trace.torque_request_nm[mpc]
    assert np.all((req >= -73.0) & (req <= 320.0))
    assert np.all(trace.torque_request_mode[mpc] == TorqueRequestMode.OVERRIDE)
    # realised one step later (except where the ECU's anti-stall floor or the limits act)
    k = np.flatnonzero(mpc[:-1])
    free = (trace.meas_engine_speed_rad_s[k + 1] > 75.0) & (np.abs(req[: k.size]) < 300.0)
    gap = np.abs(trace.engine_torque_nm[k + 1] - trace.engine_torque_setpoint_nm[k])[free]
    assert np.max(gap) < 1e-6, f"the ECU missed the move by {np.max(gap):.3g} Nm"
    assert np.max(np.abs(np.diff(trace.engine_torque_nm))) <= 20.0 + tol


@pytest.mark.parametrize("run", RUNS, ids=_ids)
def test_takeover_and_handback_are_smooth(traces, run):
    trace = traces[run]
    state = trace.state
    step = P.handback_rate_nm_s * trace.dt_s
    starts = np.flatnonzero((state[1:] == TcuState.LAUNCH) & (state[:-1] != TcuState.LAUNCH)) + 1
    engaged = np.flatnonzero((state[1:] == TcuState.ENGAGED) & (state[:-1] != TcuState.ENGAGED))
    assert starts.size and engaged.size == starts.size
    for k0 in starts:
        # bumpless takeover: the first move starts from the ECU's actual torque
        assert trace.torque_request_mode[k0 - 1] == TorqueRequestMode.NONE
        assert abs(trace.engine_torque_setpoint_nm[k0] - trace.engine_torque_nm[k0]) <= 20.0
    for k in engaged + 1:
        left = np.flatnonzero(state[k:] != TcuState.ENGAGED)
        seg = slice(k, k + left[0] if left.size else None)
        mode = trace.torque_request_mode[seg]
        req = trace.torque_request_nm[seg]
        assert abs(req[0] - trace.engine_torque_nm[k]) <= step + 1e-9, "starts at the actual"
        over = mode == TorqueRequestMode.OVERRIDE
        assert not over[-1], "the torque is handed back to the driver"
        n_over = int(np.argmin(over))
        assert np.all(over[:n_over]) and not np.any(over[n_over:]), "released once, for good"
        assert np.all(np.abs(np.diff(req[:n_over])) <= step + 1e-9)
        # the engine torque moves smoothly through the hand-back and the release
        te = trace.engine_torque_nm[k : k + n_over + 20]
        assert np.max(np.abs(np.diff(te))) < 3.0, f"{np.max(np.abs(np.diff(te))):.2f} Nm/step"
        # the clutch closes on a ramp
        cmd = trace.throwout_cmd_mm[seg]
        assert np.all(np.diff(cmd) <= P.close_rate_mm_s * trace.dt_s + 1e-9)


def test_kiss_point_identified_in_the_first_launch(traces):
    for name, seed in RUNS:
        first = launch_metrics(traces[(name, seed)])[0]
        start_error = P.kisspoint_initial_mm - first.kisspoint_true_mm
        assert abs(start_error) >= 0.25, "the TCU starts well off the truth"
        assert abs(first.kisspoint_error_mm) < KISS_ERROR_FIRST_LAUNCH_MM, (
            f"{name}-{seed}: {first.kisspoint_error_mm:+.3f} mm after the first launch"
        )
        assert first.ident_slots >= 3 and first.ident_iterations_max >= 1


def test_kiss_point_tracks_the_drift_over_repeated_launches(traces):
    trace = traces[("repeated_launches", 3)]
    metrics = launch_metrics(trace)
    true = np.array([m.kisspoint_true_mm for m in metrics])
    est = np.array([m.kisspoint_estimate_mm for m in metrics])
    assert np.allclose(np.diff(true), 0.05), f"the plant's drift: {true}"
    err = est - true
    assert np.max(np.abs(err)) < KISS_ERROR_TRACKING_MM, f"errors {np.round(err, 3)} mm"
    # Each new engagement resets the identification window and keeps the estimate.
    starts = np.flatnonzero(np.diff((trace.state == TcuState.LAUNCH).astype(int)) == 1) + 1
    for k in starts:
        assert trace.ident_window_samples[k] == 0
        assert trace.kisspoint_estimate_mm[k] == trace.kisspoint_estimate_mm[k - 1]


@pytest.mark.parametrize("seed", [2, 12])
def test_hill_start_holds_the_car_and_does_not_roll_back(traces, seed):
    trace = traces[("launch_uphill", seed)]
    m = launch_metrics(trace)[0]
    assert m.min_position_m > -ROLLBACK_MAX_M, f"rolled back {-m.min_position_m * 100:.1f} cm"
    k0 = round(m.request_time_s / trace.dt_s)
    assert np.min(trace.true_vehicle_speed_m_s[k0:]) > -0.02
    # While the driver releases the brake the clutch holds the grade (MPC constraint (14)):
    # the pre-load ramps up (at the jerk-bounded rate of the lightest car the mass estimate
    # allows, here the first launch's) to the grade torque at the hold's mass (the estimate,
    # nominal here, plus hold_std_factor sigma), and holds it, before the brake is off.
    hold = (trace.state == TcuState.LAUNCH) & (trace.brake_pedal_pct > P.launch_brake_release_pct)
    est = P.mass_estimator()
    grade_nm = est.road_load_nm(0.0, float(np.arctan(0.08))) / P.total_ratio
    sp = trace.clutch_torque_setpoint_nm[hold]
    j_v = est.inertia_kg_m2(est.lower_mass_kg)
    step = P.clutch_jerk_margin * P.plan_jerk_m_s3 * j_v * P.dt_s
    step /= P.wheel_radius_m * P.total_ratio
    ramp = math.ceil(grade_nm / step) + 1
    assert np.all(np.diff(sp) <= step + 1e-9), sp
    assert hold.sum() >= ramp + 5 and np.all(np.abs(sp[ramp:] - grade_nm) < 2.0), sp


def test_ecu_timeout_mid_launch_is_safe_and_the_launch_completes():
    # The ECU's frame timed out from 2.7 s to 2.78 s: bridged for input_debounce_steps - 1
    # steps, then FAULT until it is back (plus the recovery steps).
    p = P

    def ecu_lost(t: float, inputs):
        return dataclasses.replace(inputs, ecu_valid=False) if 2.7 <= t < 2.78 else inputs

    trace = run_closed_loop(load_scenario("launch_flat"), input_hook=ecu_lost)
    fault = trace.state == TcuState.FAULT
    t_fault = trace.time_s[fault]
    first = 2.7 + (p.input_debounce_steps - 1) * p.dt_s
    assert t_fault.min() == pytest.approx(first) and t_fault.max() < 2.78 + 0.1
    assert np.all(trace.fault[fault] == FaultCode.ECU_TIMEOUT)
    assert np.all(trace.torque_request_mode[fault] == TorqueRequestMode.NONE)
    assert np.all(trace.throwout_cmd_mm[fault] == 0.0)
    assert not trace.stalled and trace.min_engine_speed_rad_s > 60.0
    m = launch_metrics(trace)[0]
    assert m.locked and m.lockup_time_s > 2.8, "re-launched from rolling and locked"
    assert TcuState.ENGAGED in trace.state[-10:]


def test_tcu_inputs_never_touch_the_plant_truth():
    class NoTruth:
        def __getattr__(self, name):
            raise AssertionError(f"the TCU's inputs read the plant's truth ({name})")

    plant = Plant(load_scenario("launch_flat").plant_params(), 1)
    out = plant.sample()
    blind = dataclasses.replace(out, truth=NoTruth())
    ecu = Rx(EcuEngineStatus(False, False, True, 2.5, 83.8, 0.0, False), True)

    def inputs(plant_out):
        driveline, vehicle, _, driver = sensor_frames(plant_out)
        return tcu_inputs(ecu, Rx(driveline, True), Rx(vehicle, True), Rx(driver, True))

    assert inputs(blind) == inputs(out)


def test_closed_loop_is_reproducible():
    sc = load_scenario("launch_flat")
    a = run_closed_loop(sc, seed=5, duration_s=4.0)
    b = run_closed_loop(sc, seed=5, duration_s=4.0)
    c = run_closed_loop(sc, seed=6, duration_s=4.0)
    for f in dataclasses.fields(ClosedLoopTrace):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray) and f.name != "step_time_us":
            assert np.array_equal(va, vb, equal_nan=va.dtype.kind == "f"), f.name
    assert not np.array_equal(a.meas_engine_speed_rad_s, c.meas_engine_speed_rad_s)


def test_run_closed_loop_rejects_bad_arguments():
    with pytest.raises(ValueError, match="duration_s"):
        run_closed_loop("launch_flat", duration_s=-1.0)
    slow_tcu = dataclasses.replace(P, dt_s=0.02, mpc=dataclasses.replace(P.mpc, dt_s=0.02))
    with pytest.raises(ValueError, match="differ"):
        run_closed_loop("launch_flat", tcu_params=slow_tcu)
    with pytest.raises(ValueError, match="Scenario"):
        run_closed_loop(42)  # type: ignore[arg-type]
    short = launch_metrics(run_closed_loop("launch_flat", duration_s=2.3))  # launch at 2.0 s
    assert len(short) == 1 and not short[0].locked and math.isnan(short[0].engagement_time_s)
