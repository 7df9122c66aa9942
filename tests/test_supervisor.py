"""Launch supervisor: references (the no-lurch plan), input checks and the state machine.

Pure logic, synthetic inputs: every transition of IDLE -> LAUNCH -> LOCKUP -> ENGAGED ->
OPENING -> IDLE, the aborts, the stall-risk reaction, FAULT and its recovery.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from firmware_sim.tcu.input_check import check_inputs
from firmware_sim.tcu.io import TcuInputs
from firmware_sim.tcu.mpc_params import MpcPhase
from firmware_sim.tcu.params import TcuParams
from firmware_sim.tcu.references import (
    LaunchPlan,
    engagement_time_s,
    launch_speed_rad_s,
    plan_jerk_m_s3,
    plan_launch,
    ramp_towards,
    smoothstep,
)
from firmware_sim.tcu.supervisor import Supervisor, SupervisorInputs
from firmware_sim.values import FaultCode, TcuState

P = TcuParams()
DT = P.dt_s


# -- references ---------------------------------------------------------------------------------


def _plan(pedal=30.0, w_e0=83.8, w_c0=0.0, start=1.0, clutch_start=1.0) -> LaunchPlan:
    return plan_launch(P, start, pedal, w_e0, w_c0, clutch_start_time_s=clutch_start)


def test_smoothstep_and_ramp():
    s = smoothstep([-1.0, 0.0, 0.5, 1.0, 2.0])
    assert np.allclose(s, [0.0, 0.0, 0.5, 1.0, 1.0])
    assert ramp_towards(0.0, 10.0, 3.0) == 3.0
    assert ramp_towards(0.0, -10.0, 3.0) == -3.0
    assert ramp_towards(9.0, 10.0, 3.0) == 10.0
    with pytest.raises(ValueError, match="max_step"):
        ramp_towards(0.0, 1.0, -1.0)


def test_launch_speed_and_time_follow_the_pedal():
    speeds = [launch_speed_rad_s(P, x) for x in (0.0, 30.0, 60.0, 100.0, 150.0)]
    times = [engagement_time_s(P, x) for x in (0.0, 30.0, 60.0, 100.0, 150.0)]
    assert speeds[0] == P.launch_speed_min_rad_s and speeds[-1] == P.launch_speed_max_rad_s
    assert all(b > a for a, b in zip(speeds[:4], speeds[1:4], strict=False))
    assert times[0] == P.engagement_time_max_s and times[-1] == P.engagement_time_min_s
    assert all(b < a for a, b in zip(times[:4], times[1:4], strict=False))


@pytest.mark.parametrize("pedal", [10.0, 30.0, 40.0, 60.0, 100.0])
def test_plan_lands_the_slip_on_zero_at_the_landing_rate(pedal):
    """The no-lurch lock-up: the slip reference lands, lockup_landing_s before T, on the line
    k_push (T - t) and crosses zero on it at T; the engine then accelerates with the vehicle
    (less k_push)."""
    plan = _plan(pedal)
    t_lock = plan.lockup_time_s
    assert math.isclose(t_lock, 1.0 + plan.engagement_time_s)
    assert plan.engagement_time_s >= engagement_time_s(P, pedal) - 1e-12
    w_e, w_c = plan.references([1.0, t_lock])
    assert w_e[0] == pytest.approx(83.8) and w_c[0] == pytest.approx(0.0)
    assert w_e[1] == pytest.approx(w_c[1]) == pytest.approx(plan.launch_speed_rad_s)
    k = P.lockup_push_rad_s2
    landing = np.linspace(t_lock - P.lockup_landing_s, t_lock, 26)
    slip, slip_rate = plan.slip_reference(landing)
    np.testing.assert_allclose(slip, k * (t_lock - landing), atol=1e-9)
    np.testing.assert_allclose(slip_rate, -k, atol=1e-9)
    # The engine already accelerates with the vehicle at lock-up: no dip of the acceleration.
    h = 1e-4
    we_a, wc_a = plan.references([t_lock - h, t_lock])
    assert (wc_a[1] - wc_a[0]) / h == pytest.approx(plan.clutch_accel_rad_s2, rel=1e-2)
    assert (we_a[1] - we_a[0]) / h == pytest.approx(plan.clutch_accel_rad_s2 - k, rel=1e-2)
    assert plan.clutch_accel_rad_s2 > 0.0


@pytest.mark.parametrize("pedal", [15.0, 30.0, 60.0, 80.0, 100.0])
def test_plan_keeps_the_design_jerk_and_the_largest_acceleration(pedal):
    """The clutch-speed reference's jerk-limited start at the vehicle, R_w a_c / (r1 rd tau),
    is at most the pedal's design jerk and its acceleration at most launch_accel_max_m_s2."""
    plan = _plan(pedal)
    to_vehicle = P.wheel_radius_m / P.total_ratio
    accel = plan.clutch_accel_rad_s2 * to_vehicle
    assert accel <= P.launch_accel_max_m_s2 + 1e-9
    assert accel / plan.clutch_jerk_time_s <= plan_jerk_m_s3(P, pedal) + 1e-9
    assert plan.jerk_m_s3 == plan_jerk_m_s3(P, pedal)
    assert plan_jerk_m_s3(P, 60.0) == P.plan_jerk_m_s3
    assert plan_jerk_m_s3(P, 100.0) == P.plan_jerk_full_pedal_m_s3


@pytest.mark.parametrize("slope_rad", [0.0, 0.08, 0.16])
@pytest.mark.parametrize("pedal", [5.0, 15.0, 30.0, 45.0, 55.0, 60.0, 65.0, 80.0, 100.0])
def test_the_clutch_reference_stops_accelerating_harder_before_the_lock_up(pedal, slope_rad):
    """The clutch-speed reference's acceleration ramp ends at least accel_settle_s before T: the
    clutch torque has stopped rising when the slip lands (a ramp that ends at the landing leaves
    the actuator catching up as the slip closes: the lurch at 60 % pedal)."""
    plan = plan_launch(P, 1.0, pedal, 83.8, 0.0, 1.0, slope_rad=slope_rad)
    t_lock = plan.lockup_time_s
    assert plan.engagement_time_s - plan.clutch_jerk_time_s >= P.accel_settle_s - 1e-12
    h = 1e-3
    times = np.linspace(t_lock - P.accel_settle_s, t_lock - h, 12)
    _, w_c = plan.references(np.concatenate([times, times + h]))
    accel = (w_c[12:] - w_c[:12]) / h
    np.testing.assert_allclose(accel, plan.clutch_accel_rad_s2, rtol=1e-6)
    unsettled = dataclasses.replace(P, accel_settle_s=0.0)
    assert (
        plan.engagement_time_s
        >= plan_launch(unsettled, 1.0, pedal, 83.8, 0.0, 1.0, slope_rad=slope_rad).engagement_time_s
        - 1e-12
    )  # the settling only ever lengthens the plan


@pytest.mark.parametrize(
    ("changes", "w_c0"),
    [
        ({"accel_settle_s": 0.5}, 250.0),
        ({"clutch_jerk_time_s": 0.5}, 250.0),
        ({"clutch_jerk_time_s": 0.6, "accel_settle_s": 0.45}, 150.0),
        ({"launch_accel_max_m_s2": 3.0, "accel_settle_s": 0.6}, 0.0),
    ],
)
@pytest.mark.parametrize("pedal", [30.0, 60.0, 100.0])
def test_the_settling_holds_for_other_calibrations(changes, w_c0, pedal):
    """Also where the ramp is the shortest one (clutch_jerk_time_s) or rises to the largest
    acceleration: it ends at least accel_settle_s before T."""
    params = dataclasses.replace(P, **changes)
    plan = plan_launch(params, 1.0, pedal, 83.8 + w_c0, w_c0, 1.0)
    assert plan.engagement_time_s - plan.clutch_jerk_time_s >= params.accel_settle_s - 1e-12
    accel = plan.clutch_accel_rad_s2 * params.wheel_radius_m / params.total_ratio
    assert accel <= params.launch_accel_max_m_s2 + 1e-9


def test_plan_is_smooth_and_its_slip_rate_matches_the_references():
    plan = _plan(30.0)
    t = np.arange(1.0, plan.lockup_time_s + 0.6, 1e-3)
    w_e, w_c = plan.references(t)
    slip, slip_rate = plan.slip_reference(t)
    assert np.all(np.diff(w_c) >= -1e-12), "the clutch-speed reference never falls"
    accel_c = np.diff(w_c) / 1e-3
    assert accel_c[0] < 1.0, "the clutch reference starts with zero acceleration"
    assert np.max(np.abs(np.diff(accel_c))) < 1.0, "no step in the clutch acceleration (jerk)"
    numeric = np.diff(slip) / 1e-3
    mid = 0.5 * (slip_rate[1:] + slip_rate[:-1])
    # away from the landing line's two kinks: its steeper slope from T on, its end at -push_max
    t_mid = 0.5 * (t[1:] + t[:-1])
    t_end = plan.lockup_time_s + P.lockup_push_max_rad_s / P.lockup_push_after_rad_s2
    smooth = (np.abs(t_mid - t_end) > 2e-3) & (np.abs(t_mid - plan.lockup_time_s) > 2e-3)
    err = np.max(np.abs(numeric - mid)[smooth])
    assert err < 0.05, f"slip_reference's rate differs from the slip's by {err:.3f} rad/s^2"
    before = t <= plan.lockup_time_s
    assert np.all(w_e[before] >= plan.engine_speed_start_rad_s - 1e-9)
    assert np.all(w_e[before] <= plan.launch_speed_rad_s + 1e-9), "no engine flare in the plan"
    # After T: the slip reference goes on down the line and stops at -push_max.
    after = t > t_end + 1e-3
    assert np.allclose(slip[after], -P.lockup_push_max_rad_s)


def test_pending_clutch_start_holds_the_clutch_reference_and_the_engine_still_rises():
    plan = plan_launch(P, 1.0, 40.0, 83.8, 0.0, clutch_start_time_s=None)
    assert not plan.clutch_started and plan.lockup_time_s == math.inf
    w_e, w_c = plan.references([1.0, 1.2, 1.5, 3.0])
    assert np.all(w_c == 0.0)
    assert w_e[-1] == pytest.approx(plan.launch_speed_rad_s)
    started = plan.with_clutch_start(1.3, 0.0)
    assert started.clutch_started
    assert started.lockup_time_s == pytest.approx(1.3 + engagement_time_s(P, 40.0))
    assert started.references([1.3])[1][0] == 0.0 and started.references([2.0])[1][0] > 0.0


def test_rolling_start_keeps_a_positive_slip():
    plan = _plan(30.0, w_e0=83.8, w_c0=200.0)
    assert plan.launch_speed_rad_s == pytest.approx(200.0 + P.launch_min_slip_rad_s)
    assert plan.clutch_accel_rad_s2 > 0.0


def test_plan_rejects_bad_values():
    with pytest.raises(ValueError, match="slip_close_time_s"):
        dataclasses.replace(_plan(), slip_close_time_s=5.0)
    with pytest.raises(ValueError, match="clutch_start_time_s"):
        dataclasses.replace(_plan(), clutch_start_time_s=0.5)
    with pytest.raises(ValueError, match="engine_speed_rad_s"):
        plan_launch(P, 0.0, 30.0, math.nan, 0.0)


# -- input checks -------------------------------------------------------------------------------


def _tcu_inputs(**kw) -> TcuInputs:
    base = dict(
        engine_torque_nm=3.0,
        engine_speed_rad_s=83.8,
        driver_torque_demand_nm=0.0,
        clutch_speed_rad_s=0.0,
        wheel_speed_rad_s=0.0,
        throwout_pos_mm=4.0,
        vehicle_speed_m_s=0.0,
        load_torque_nm=51.0,
        road_slope_rad=0.0,
        accel_pedal_pct=0.0,
        brake_pedal_pct=0.0,
        launch_request=False,
    )
    base.update(kw)
    return TcuInputs(**base)


@pytest.mark.parametrize(
    ("change", "fault", "flags"),
    [
        ({}, FaultCode.NONE, ()),
        ({"ecu_valid": False}, FaultCode.ECU_TIMEOUT, ("ecu_timeout",)),
        ({"driveline_valid": False}, FaultCode.PLANT_TIMEOUT, ("plant_timeout",)),
        ({"vehicle_valid": False}, FaultCode.PLANT_TIMEOUT, ("plant_timeout",)),
        ({"driver_valid": False}, FaultCode.DRIVER_TIMEOUT, ("driver_timeout",)),
        ({"engine_speed_rad_s": math.nan}, FaultCode.INPUT_REJECTED, ("rejected",)),
        ({"throwout_pos_mm": math.inf}, FaultCode.INPUT_REJECTED, ("rejected",)),
        (
            {"ecu_valid": False, "driver_valid": False},
            FaultCode.ECU_TIMEOUT,
            ("ecu_timeout", "driver_timeout"),
        ),
    ],
)
def test_check_inputs_names_the_missing_input(change, fault, flags):
    check = check_inputs(_tcu_inputs(**change))
    assert check.fault is fault
    assert check.ok == (fault is FaultCode.NONE)
    for name in ("ecu_timeout", "plant_timeout", "driver_timeout", "rejected"):
        assert getattr(check, name) == (name in flags), name


def test_a_timed_out_frame_with_garbage_is_a_timeout_not_a_rejection():
    check = check_inputs(_tcu_inputs(ecu_valid=False, engine_speed_rad_s=math.nan))
    assert check.fault is FaultCode.ECU_TIMEOUT and not check.rejected and not check.ecu_ok


# -- state machine ------------------------------------------------------------------------------


class Driver:
    """Feeds the supervisor step by step; every field can be changed between steps."""

    def __init__(self, params: TcuParams = P) -> None:
        self.sup = Supervisor(params)
        self.k = 0
        self.values = dict(
            engine_speed_rad_s=83.8,
            clutch_speed_rad_s=0.0,
            accel_pedal_pct=0.0,
            brake_pedal_pct=0.0,
            launch_request=False,
            throwout_pos_mm=4.0,
            qp_fallback=False,
        )
        self.tcu_inputs = _tcu_inputs()

    def step(self, n: int = 1, **kw):
        self.values.update(kw)
        out = None
        for _ in range(n):
            v = self.values
            out = self.sup.step(
                SupervisorInputs(
                    time_s=self.k * DT,
                    slip_rad_s=v["engine_speed_rad_s"] - v["clutch_speed_rad_s"],
                    inputs=check_inputs(self.tcu_inputs),
                    **v,
                )
            )
            self.k += 1
        return out

    def launch(self):
        out = self.step(launch_request=True, accel_pedal_pct=30.0)
        assert out.state is TcuState.LAUNCH and out.entered
        return out


def test_idle_waits_for_a_launch_request_with_pedal():
    d = Driver()
    out = d.step(10)
    assert out.state is TcuState.IDLE and out.phase is None and out.plan is None
    assert d.step(launch_request=True, accel_pedal_pct=0.0).state is TcuState.IDLE
    assert d.step(launch_request=False, accel_pedal_pct=30.0).state is TcuState.IDLE
    out = d.launch()
    assert out.phase is MpcPhase.SLIP and out.plan is not None
    assert out.plan.clutch_started, "no brake: the clutch reference starts at once"


def test_full_engagement_sequence():
    d = Driver()
    d.launch()
    out = d.step(20, engine_speed_rad_s=150.0, clutch_speed_rad_s=60.0)
    assert out.state is TcuState.LAUNCH
    out = d.step(engine_speed_rad_s=150.0, clutch_speed_rad_s=135.0)  # slip 15 < 20
    assert out.state is TcuState.LOCKUP and out.phase is MpcPhase.LOCKUP
    # Locked: slip ~0 (noise well below the tolerances) for lock_detect_steps samples.
    rng = np.random.default_rng(0)
    states = [
        d.step(
            engine_speed_rad_s=150.0 + 0.1 * rng.standard_normal(), clutch_speed_rad_s=150.0
        ).state
        for _ in range(P.lock_detect_steps)
    ]
    assert states[-1] is TcuState.ENGAGED and states[-2] is TcuState.LOCKUP, states
    assert d.step(10).state is TcuState.ENGAGED
    # The driver brakes to a stop (request dropped): the clutch opens.
    out = d.step(launch_request=False, accel_pedal_pct=0.0, brake_pedal_pct=30.0)
    assert out.state is TcuState.OPENING and out.phase is None
    assert d.step(5, throwout_pos_mm=2.0).state is TcuState.OPENING
    assert d.step(throwout_pos_mm=0.3).state is TcuState.IDLE


def test_lockup_is_not_engaged_while_a_small_slip_remains_and_times_out():
    d = Driver()
    d.launch()
    d.step(engine_speed_rad_s=150.0, clutch_speed_rad_s=140.0)
    # A constant 0.8 rad/s slip: every sample is within lock_slip_tol, the mean is not.
    n = round(P.lockup_timeout_s / DT)
    states = [d.step(clutch_speed_rad_s=149.2).state for _ in range(n)]
    assert states[-2] is TcuState.LOCKUP
    assert states[-1] is TcuState.ENGAGED, "the lock-up timeout closes the clutch anyway"


def test_lockup_by_time_near_the_planned_engagement():
    d = Driver()
    out = d.launch()
    t_lock = out.plan.lockup_time_s
    # the first step whose time (k x DT, as the supervisor sees it) reaches the plan's end
    n = next(k for k in range(1, 1000) if k * DT >= t_lock - P.lockup_lead_s)
    states = [d.step(engine_speed_rad_s=150.0, clutch_speed_rad_s=80.0).state for _ in range(n)]
    assert states[-2] is TcuState.LAUNCH and states[-1] is TcuState.LOCKUP


def test_rolling_start_enters_lockup_only_after_the_slip_has_opened():
    """Engine slower than the clutch at the start: passing through a small slip on the way up
    is not the lock-up."""
    d = Driver()
    d.step(clutch_speed_rad_s=150.0)
    d.launch()
    for w_e in (84.0, 120.0, 140.0, 150.0, 155.0, 165.0):
        assert d.step(engine_speed_rad_s=w_e).state is TcuState.LAUNCH, w_e
    assert d.step(engine_speed_rad_s=175.0).state is TcuState.LAUNCH  # slip 25: opened
    assert d.step(engine_speed_rad_s=165.0).state is TcuState.LOCKUP  # slip 15


@pytest.mark.parametrize(
    "abort",
    [
        {"launch_request": False},
        {"accel_pedal_pct": 0.0},
        {"brake_pedal_pct": 20.0},
    ],
    ids=["request dropped", "pedal released", "brake pressed"],
)
def test_launch_abort_opens_the_clutch(abort):
    d = Driver()
    d.launch()
    assert d.step(10, engine_speed_rad_s=120.0, clutch_speed_rad_s=10.0).state is TcuState.LAUNCH
    out = d.step(**abort)
    assert out.state is TcuState.OPENING and out.fault is FaultCode.NONE


def test_hill_start_brake_release_is_not_an_abort_and_starts_the_clutch_reference():
    d = Driver()
    out = d.step(launch_request=True, accel_pedal_pct=5.0, brake_pedal_pct=30.0)
    assert out.state is TcuState.LAUNCH and not out.plan.clutch_started
    for brake in np.linspace(28.0, 1.0, 10):
        out = d.step(brake_pedal_pct=float(brake), accel_pedal_pct=20.0)
        assert out.state is TcuState.LAUNCH and not out.plan.clutch_started
    out = d.step(brake_pedal_pct=0.0)  # the clutch starts with the brake fully released
    assert out.state is TcuState.LAUNCH and out.plan.clutch_started
    assert out.plan.clutch_start_time_s == pytest.approx((d.k - 1) * DT)
    # The plan followed the pedal while it rose (within plan_freeze_s of the start).
    assert out.plan.launch_speed_rad_s == pytest.approx(launch_speed_rad_s(P, 20.0))
    # Pressing the brake again, once released, aborts.
    assert d.step(brake_pedal_pct=20.0).state is TcuState.OPENING


def test_plan_stops_following_the_pedal_after_the_freeze_time():
    d = Driver()
    d.launch()
    d.step(round(P.plan_freeze_s / DT) + 2)
    out = d.step(accel_pedal_pct=90.0)
    assert out.plan.launch_speed_rad_s == pytest.approx(launch_speed_rad_s(P, 30.0))


@pytest.mark.parametrize("state_steps", ["launch", "engaged"])
def test_stall_risk_opens_the_clutch(state_steps):
    d = Driver()
    d.launch()
    if state_steps == "engaged":
        d.step(engine_speed_rad_s=150.0, clutch_speed_rad_s=140.0)
        out = d.step(P.lock_detect_steps, clutch_speed_rad_s=150.0)
        assert out.state is TcuState.ENGAGED
    out = d.step(engine_speed_rad_s=P.stall_risk_speed_rad_s - 1.0)
    assert out.state is TcuState.OPENING
    assert out.stall_risk and out.fault is FaultCode.STALL_RISK


def test_engaged_opens_when_the_engine_slows_down_in_gear():
    d = Driver()
    d.launch()
    d.step(engine_speed_rad_s=150.0, clutch_speed_rad_s=140.0)
    assert d.step(P.lock_detect_steps, clutch_speed_rad_s=150.0).state is TcuState.ENGAGED
    out = d.step(engine_speed_rad_s=P.engaged_open_speed_rad_s - 1.0, clutch_speed_rad_s=79.0)
    assert out.state is TcuState.OPENING and not out.stall_risk


@pytest.mark.parametrize(
    ("bad", "fault"),
    [
        ({"ecu_valid": False}, FaultCode.ECU_TIMEOUT),
        ({"driveline_valid": False}, FaultCode.PLANT_TIMEOUT),
        ({"driver_valid": False}, FaultCode.DRIVER_TIMEOUT),
        ({"load_torque_nm": math.nan}, FaultCode.INPUT_REJECTED),
    ],
)
def test_fault_from_any_state_and_recovery_to_idle(bad, fault):
    for reach in ("idle", "launch", "engaged"):
        d = Driver()
        if reach != "idle":
            d.launch()
        if reach == "engaged":
            d.step(engine_speed_rad_s=150.0, clutch_speed_rad_s=140.0)
            assert d.step(P.lock_detect_steps, clutch_speed_rad_s=150.0).state is TcuState.ENGAGED
        d.tcu_inputs = _tcu_inputs(**bad)
        out = d.step(3)
        assert out.state is TcuState.FAULT and out.fault is fault and out.phase is None, reach
        # Valid again: FAULT for fault_recover_steps - 1 more steps, then IDLE; a glitch in
        # between restarts the count.
        d.tcu_inputs = _tcu_inputs()
        d.step(P.fault_recover_steps - 1)
        d.tcu_inputs = _tcu_inputs(**bad)
        assert d.step().state is TcuState.FAULT
        d.tcu_inputs = _tcu_inputs()
        states = [d.step(launch_request=False).state for _ in range(P.fault_recover_steps)]
        assert states[:-1] == [TcuState.FAULT] * (P.fault_recover_steps - 1), reach
        assert states[-1] is TcuState.IDLE, reach
        assert d.step().fault is FaultCode.NONE


def test_repeated_qp_fallbacks_are_a_fault():
    d = Driver()
    d.launch()
    out = d.step(P.qp_fault_steps - 1, qp_fallback=True)
    assert out.state is TcuState.LAUNCH, "isolated fallbacks are handled by the MPC's fallback"
    out = d.step(qp_fallback=False)
    out = d.step(P.qp_fault_steps - 1, qp_fallback=True)
    assert out.state is TcuState.LAUNCH, "the count restarts after an optimal solve"
    out = d.step(qp_fallback=True)
    assert out.state is TcuState.FAULT and out.fault is FaultCode.QP_FAILURE
    states = [d.step(qp_fallback=False, launch_request=False).state for _ in range(10)]
    assert states[-1] is TcuState.IDLE


def test_supervisor_rejects_wrong_params():
    with pytest.raises(ValueError, match="TcuParams"):
        Supervisor("not params")  # type: ignore[arg-type]
