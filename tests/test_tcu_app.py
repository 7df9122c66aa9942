"""TcuApp.step: one 10 ms step of the joint structure on typed inputs and outputs.

Synthetic inputs (no plant) for the per-state commands: standby in IDLE, the bumpless OVERRIDE
takeover with the ECU's lag compensated, the torque hand-back ramp and the clutch closing in
ENGAGED, the safe reaction in FAULT and the recovery; plus the parameters (and their TOML
section), the rig's timing record and the firmware's import hygiene (no CAN, no rig, no wall
clock).
"""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.ecu import EcuFirmware, EcuInputs, EcuParams
from firmware_sim.ecu import TorqueRequestMode as EcuMode
from firmware_sim.tcu.app import TcuApp
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.driveline_model import DrivelineParams
from firmware_sim.tcu.estimator import EstimatorParams, TorqueModel
from firmware_sim.tcu.io import (
    FaultCode,
    IdentStatus,
    QpStatus,
    TcuInputs,
    TcuOutputs,
    TcuState,
    TorqueRequestMode,
)
from firmware_sim.tcu.kisspoint import IdentParams
from firmware_sim.tcu.mpc_params import MpcParams, MpcPhase
from firmware_sim.tcu.params import TcuParams
from hil.node.timing import StepTimer
from hil.plant.params import VehicleParams
from hil.run.closedloop import run_closed_loop
from hil.scenario.load import ScenarioError, load_scenario

P = TcuParams()
RATIO = P.total_ratio
ROOT = Path(__file__).resolve().parents[1]
PARK_MM = P.ident.lower_mm - P.learn.park_below_lower_mm
"""Where an unlearned TCU parks the bearing (below every kiss point it may find)."""


def inputs(**kw) -> TcuInputs:
    """A standing car at idle, clutch open, no pedal; any field can be overridden."""
    base = dict(
        engine_torque_nm=2.5,
        engine_speed_rad_s=83.8,
        driver_torque_demand_nm=-8.0,
        clutch_speed_rad_s=0.0,
        wheel_speed_rad_s=0.0,
        throwout_pos_mm=PARK_MM,
        vehicle_speed_m_s=0.0,
        load_torque_nm=51.2,
        road_slope_rad=0.0,
        accel_pedal_pct=0.0,
        brake_pedal_pct=0.0,
        launch_request=False,
    )
    base.update(kw)
    return TcuInputs(**base)


def moving(speed_rad_s: float, **kw) -> TcuInputs:
    """Engine and clutch at the same speed (locked or about to lock), pedal pressed."""
    values = dict(
        engine_speed_rad_s=speed_rad_s,
        clutch_speed_rad_s=speed_rad_s,
        wheel_speed_rad_s=speed_rad_s / RATIO,
        vehicle_speed_m_s=speed_rad_s / RATIO * 0.3,
        launch_request=True,
        accel_pedal_pct=30.0,
    )
    values.update(kw)
    return inputs(**values)


def run(app: TcuApp, inp: TcuInputs, n: int) -> list[TcuOutputs]:
    return [app.step(inp) for _ in range(n)]


def engage(
    app: TcuApp, torque_nm: float = 100.0, seen: list[TcuOutputs] | None = None
) -> TcuOutputs:
    """Drive the app to ENGAGED with synthetic inputs: launch, slip 0 -> LOCKUP -> locked
    (every output on the way appended to `seen`)."""
    seen = [] if seen is None else seen
    run(app, inputs(), 5)
    out = app.step(inputs(launch_request=True, accel_pedal_pct=30.0))
    seen.append(out)
    assert out.state is TcuState.LAUNCH
    for _ in range(2 + P.lock_detect_steps):
        out = app.step(moving(150.0, engine_torque_nm=torque_nm, driver_torque_demand_nm=60.0))
        seen.append(out)
        if out.state is TcuState.ENGAGED:
            return out
    raise AssertionError(f"not ENGAGED but {out.state!r}")


def test_idle_waits_at_standby_with_no_torque_request():
    app = TcuApp(P)
    outs = run(app, inputs(), 20)
    out = outs[-1]
    assert isinstance(out, TcuOutputs) and out.state is TcuState.IDLE
    assert out.throwout_cmd_mm == pytest.approx(PARK_MM), "not learned: never at the guess"
    assert out.torque_request_mode is TorqueRequestMode.NONE
    assert out.qp_status is QpStatus.NOT_RUN and out.ident_status is IdentStatus.NO_DATA
    assert out.fault is FaultCode.NONE and not out.fault_qp_fallback
    assert out.kisspoint_estimate_mm == P.kisspoint_initial_mm
    assert abs(out.clutch_torque_estimate_nm) < 5.0, "an open clutch transmits nothing"


def test_takeover_is_bumpless_and_the_ecu_lag_is_compensated():
    """First OVERRIDE step: the MPC's engine-torque move starts within the rate limit (12) of
    the ECU's actual torque, and the request is what the ECU's build-up (nominal lag, rate
    limit) turns into exactly that move one step later."""
    ecu_params = EcuParams(initial_torque_nm=2.5)
    app = TcuApp(P)
    run(app, inputs(), 10)
    out = app.step(inputs(launch_request=True, accel_pedal_pct=30.0))
    assert out.state is TcuState.LAUNCH and out.torque_request_mode is TorqueRequestMode.OVERRIDE
    assert out.qp_status is QpStatus.OPTIMAL
    te_star = app.engine_torque_setpoint_nm
    assert abs(te_star - 2.5) <= P.mpc.engine_torque_rate_max_nm_per_step + 1e-6
    assert te_star > 2.5 + 5.0, "the launch asks for torque"
    ecu = EcuFirmware(ecu_params)
    nxt = ecu.step(
        EcuInputs(
            engine_speed_rad_s=83.8,
            accel_pedal_pct=30.0,
            torque_request_nm=out.torque_request_nm,
            request_mode=EcuMode(int(out.torque_request_mode)),
            request_valid=True,
        )
    )
    assert nxt.request_honoured
    assert nxt.engine_torque_actual_nm == pytest.approx(te_star, abs=1e-9)


def test_engaged_hands_the_torque_back_on_a_ramp_and_closes_the_clutch():
    app = TcuApp(P)
    seen: list[TcuOutputs] = []
    out = engage(app, torque_nm=100.0, seen=seen)
    step_nm = P.handback_rate_nm_s * P.dt_s
    # The ramp starts from the ECU's actual torque (bumpless) as far as the request's rate
    # limit (12) from the last launch request allows (the synthetic inputs hold the actual
    # torque at 100 Nm whatever the MPC asks), then moves towards the demand.
    last = seen[-2]
    assert last.torque_request_mode is TorqueRequestMode.OVERRIDE
    window = P.mpc.engine_torque_rate_max_nm_per_step - P.torque_request_resolution_nm
    lo, hi = last.torque_request_nm - window, last.torque_request_nm + window
    start = min(max(100.0 - step_nm, lo), hi)
    assert out.torque_request_mode is TorqueRequestMode.OVERRIDE
    assert out.torque_request_nm == pytest.approx(start)
    assert abs(out.torque_request_nm - last.torque_request_nm) <= 20.0
    requests, modes, cmds = (
        [out.torque_request_nm],
        [out.torque_request_mode],
        [out.throwout_cmd_mm],
    )
    actual = out.torque_request_nm
    for _ in range(250):  # the capacity rises at the jerk-bounded rate: about 1.3 s to closed
        # the bearing follows the command (else the tracking monitor faults the TCU)
        out = app.step(
            moving(
                150.0,
                engine_torque_nm=actual,
                driver_torque_demand_nm=60.0,
                throwout_pos_mm=out.throwout_cmd_mm,
            )
        )
        assert out.state is TcuState.ENGAGED and out.qp_status is QpStatus.NOT_RUN
        modes.append(out.torque_request_mode)
        cmds.append(out.throwout_cmd_mm)
        if out.torque_request_mode is TorqueRequestMode.OVERRIDE:
            requests.append(out.torque_request_nm)
            actual = out.torque_request_nm
    steps = np.abs(np.diff(requests))
    assert np.all(steps <= step_nm + 1e-9), f"hand-back steps up to {steps.max():.2f} Nm"
    assert abs(requests[-1] - 60.0) <= P.handback_tol_nm + step_nm
    released = modes.index(TorqueRequestMode.NONE)
    assert all(m is TorqueRequestMode.NONE for m in modes[released:]), "released for good"
    assert released == pytest.approx((start - 60.0) / step_nm, abs=2)
    # The clutch closes on a ramp to x_cls + margin and stays there.
    assert np.all(np.diff(cmds) <= P.close_rate_mm_s * P.dt_s + 1e-9)
    assert cmds[-1] == pytest.approx(P.closed_position_mm)
    assert out.clutch_torque_setpoint_nm == pytest.approx(425.04, abs=0.1), "full capacity"


@pytest.mark.parametrize(
    ("bad", "code", "flag"),
    [
        ({"ecu_valid": False}, FaultCode.ECU_TIMEOUT, "fault_ecu_timeout"),
        ({"driveline_valid": False}, FaultCode.PLANT_TIMEOUT, "fault_plant_timeout"),
        ({"vehicle_valid": False}, FaultCode.PLANT_TIMEOUT, "fault_plant_timeout"),
        ({"driver_valid": False}, FaultCode.DRIVER_TIMEOUT, "fault_driver_timeout"),
        ({"engine_speed_rad_s": math.nan}, FaultCode.INPUT_REJECTED, None),
    ],
)
def test_fault_releases_the_torque_opens_the_clutch_and_recovers(bad, code, flag):
    app = TcuApp(P)
    run(app, inputs(), 5)
    launch = inputs(launch_request=True, accel_pedal_pct=30.0, engine_speed_rad_s=120.0)
    outs = run(app, launch, 10)
    assert outs[-1].state is TcuState.LAUNCH
    assert outs[-1].torque_request_mode is TorqueRequestMode.OVERRIDE
    lost = dataclasses.replace(launch, **bad)
    if code is not FaultCode.INPUT_REJECTED:
        # A lost input is bridged (last valid values) for input_debounce_steps - 1 steps.
        for out in run(app, lost, P.input_debounce_steps - 1):
            assert out.state is TcuState.LAUNCH and out.fault is FaultCode.NONE
    outs = run(app, lost, 3)
    for out in outs:
        assert out.state is TcuState.FAULT and out.fault is code
        assert out.torque_request_mode is TorqueRequestMode.NONE
        assert out.throwout_cmd_mm == 0.0 and out.clutch_torque_setpoint_nm == 0.0
        assert out.qp_status is QpStatus.NOT_RUN
        assert math.isfinite(out.clutch_torque_estimate_nm)
        assert math.isfinite(out.engine_speed_ref_rad_s) and out.engine_speed_ref_rad_s >= 0.0
        if flag is not None:
            assert getattr(out, flag)
    # Inputs valid again: FAULT for fault_recover_steps - 1 steps, then IDLE (the driver has
    # released the pedal meanwhile), with the clutch back at its park position (not learned).
    outs = run(app, inputs(), P.fault_recover_steps)
    assert [o.state for o in outs[:-1]] == [TcuState.FAULT] * (P.fault_recover_steps - 1)
    assert outs[-1].state is TcuState.IDLE and outs[-1].fault is FaultCode.NONE
    assert outs[-1].throwout_cmd_mm == pytest.approx(PARK_MM, abs=0.05)


@pytest.mark.parametrize(
    "name", [f.name for f in dataclasses.fields(TcuInputs) if f.type in ("float", float)]
)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "12"])
def test_a_step_never_raises_on_bad_data_it_reports_a_fault(name, bad):
    """Status codes, not exceptions, on the hot path: in the middle of a launch (the MPC and
    the identification running) any input field non-finite, or not a number, is reported."""
    app = TcuApp(P)
    run(app, inputs(), 5)
    launch = inputs(launch_request=True, accel_pedal_pct=30.0, engine_speed_rad_s=120.0)
    assert run(app, launch, 10)[-1].state is TcuState.LAUNCH
    out = app.step(dataclasses.replace(launch, **{name: bad}))
    assert out.state is TcuState.FAULT and out.fault is FaultCode.INPUT_REJECTED
    assert out.torque_request_mode is TorqueRequestMode.NONE and out.throwout_cmd_mm == 0.0
    for value in (out.clutch_torque_estimate_nm, out.engine_speed_ref_rad_s, out.slack):
        assert math.isfinite(value)


def test_no_clutch_torque_while_the_engine_is_slower_than_the_clutch():
    """A rolling re-launch from idle: the clutch waits at standby until the slip is positive."""
    app = TcuApp(P)
    run(app, moving(150.0, launch_request=False, accel_pedal_pct=0.0), 5)
    rolling = inputs(
        launch_request=True,
        accel_pedal_pct=30.0,
        engine_speed_rad_s=84.0,
        clutch_speed_rad_s=150.0,
        wheel_speed_rad_s=150.0 / RATIO,
    )
    for out in run(app, rolling, 10):
        assert out.state is TcuState.LAUNCH
        assert out.clutch_torque_setpoint_nm == 0.0
        assert out.throwout_cmd_mm < app.kisspoint_used_mm
    # Slip positive (20 rad/s > clutch_gate_slip_rad_s): the gate opens, the MPC's clutch
    # torque is passed on and the clutch leaves standby.
    out = app.step(dataclasses.replace(rolling, engine_speed_rad_s=170.0))
    assert out.qp_status is QpStatus.OPTIMAL
    assert out.clutch_torque_setpoint_nm > 0.0
    assert out.throwout_cmd_mm > app.kisspoint_used_mm


def test_repeated_qp_fallbacks_put_the_tcu_in_fault_safely():
    """OSQP limited to one iteration never solves: flagged fallbacks, then QP_FAILURE."""
    params = dataclasses.replace(P, mpc=dataclasses.replace(P.mpc, osqp_max_iter=1))
    trace = run_closed_loop(load_scenario("launch_flat"), tcu_params=params, duration_s=3.0)
    mpc = np.isin(trace.state, [TcuState.LAUNCH, TcuState.LOCKUP])
    assert np.all(trace.qp_status[mpc] == QpStatus.INACCURATE_FALLBACK)
    fault = trace.state == TcuState.FAULT
    assert fault.any() and np.all(trace.fault[fault] == FaultCode.QP_FAILURE)
    assert np.all(trace.torque_request_mode[fault] == TorqueRequestMode.NONE)
    assert np.all(trace.throwout_cmd_mm[fault] == 0.0)
    assert not trace.stalled and trace.min_engine_speed_rad_s > 60.0


def test_the_rig_times_the_step():
    """The firmware keeps no clock: the CAN-free closed loop (the TCU's node there) records
    every step's wall time."""
    trace = run_closed_loop(load_scenario("launch_flat"), duration_s=0.3)
    stats = trace.timing
    assert stats.count == trace.n_steps == 30 and stats.window >= 30
    assert stats.max_us == pytest.approx(float(np.max(trace.step_time_us)))
    assert stats.p50_us == pytest.approx(float(np.median(trace.step_time_us)))
    assert not hasattr(TcuOutputs, "step_time_us") and not hasattr(TcuApp, "timing")
    timer = StepTimer(4)
    assert timer.stats.count == 0 and math.isnan(timer.stats.p50_us)
    for x in range(1, 11):
        timer.record(float(x))
    s = timer.stats
    assert (s.count, s.max_us, s.p50_us) == (10, 10.0, 8.5), "p50 over the last 4, max of all"
    with pytest.raises(ValueError, match="window"):
        StepTimer(0)


def test_app_rejects_bad_arguments():
    with pytest.raises(ValueError, match="TcuParams"):
        TcuApp("params")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="TcuInputs"):
        TcuApp(P).step({"engine_speed_rad_s": 80.0})  # type: ignore[arg-type]


# -- parameters --------------------------------------------------------------------------------


def test_params_build_consistent_sub_parameters():
    assert P.clutch_map.capacity_locked_nm == pytest.approx(425.04, abs=0.01)
    assert P.estimator_params().inertia_kg_m2 == P.j_ef_kg_m2
    mpc = P.mpc
    assert (mpc.engine_torque_min_nm, mpc.engine_torque_max_nm) == (-73.0, 320.0)
    assert mpc.clutch_torque_max_nm == 425.0 and mpc.engine_torque_rate_max_nm_per_step == 20.0
    assert P.driveline_params().total_ratio == pytest.approx(3.8 * 3.9)
    slip, lock = P.weights(MpcPhase.SLIP), P.weights(MpcPhase.LOCKUP)
    assert lock.slip_speed > 0.0 and lock.slip_speed_rate > 0.0 and slip.slip_speed_rate == 0.0
    assert list(MpcPhase) == [MpcPhase.SLIP, MpcPhase.LOCKUP], "the MPC runs in two phases only"
    # the road load (8): standing, the grade's torque alone at the hold's mass (the estimate
    # plus hold_std_factor sigma: the rolling resistance holds either way); moving, grade,
    # rolling against the motion and the air
    est = P.mass_estimator()
    hold = est.mass_kg + P.mass.hold_std_factor * est.std_kg
    assert hold == pytest.approx(1450 * (1 + 0.25 * P.mass.hold_std_factor))
    assert est.road_load_nm(0.0, 0.0) == 0.0
    assert est.road_load_nm(0.1, 0.08) == pytest.approx(hold * 9.81 * 0.3 * math.sin(0.08))
    rolling = 1450 * 9.81 * 0.3 * 0.012 * math.cos(0.08)
    aero = 0.5 * 1.2 * 0.672 * 0.3**3 * 20.0**2
    grade = 1450 * 9.81 * 0.3 * math.sin(0.08)
    assert est.road_load_nm(20.0, 0.08) == pytest.approx(grade + rolling + aero)
    assert est.road_load_nm(-2.0, 0.08) == pytest.approx(
        grade - rolling - 0.5 * 1.2 * 0.672 * 0.027 * 4
    )


def test_every_sub_default_has_one_source():
    """The parts' parameter sets are nested with their own defaults, never copied field by
    field: the defaults are the parts' classes', and no flat field repeats a nested one."""
    assert P.mpc == MpcParams() and P.ident == IdentParams() and P.clutch_map == ClutchMapParams()
    assert P.estimator_params() == EstimatorParams(), "est_* and J_ef, b_e, dt from one source"
    nominal = DrivelineParams()
    assert (P.j_ef_kg_m2, P.b_e_nm_s_rad, P.b_g_nm_s_rad, P.r1, P.rd) == (
        nominal.j_ef_kg_m2,
        nominal.b_e_nm_s_rad,
        nominal.b_g_nm_s_rad,
        nominal.r1,
        nominal.rd,
    )
    flat = {f.name for f in dataclasses.fields(TcuParams)}
    for cls, prefixes in (
        (MpcParams, ("mpc_", "")),
        (IdentParams, ("ident_",)),
        (ClutchMapParams, ("clutch_",)),
    ):
        for f in dataclasses.fields(cls):
            if f.name == "dt_s":
                continue  # the MPC's sample time must equal the TCU's step (checked)
            repeated = [p + f.name for p in prefixes if p + f.name in flat]
            assert not repeated, f"TcuParams repeats {cls.__name__}.{f.name} as {repeated}"
    # A nested value set on its own takes effect where it is used.
    app = TcuApp(dataclasses.replace(P, ident=IdentParams(slot_samples=10)))
    assert app.adaptation.ident.params.slot_samples == 10


def test_vehicle_inertia_follows_the_vehicle_fields_by_eq7():
    # The nominal value, and the plant's (true) J_v: they coincide by default.
    assert P.j_v_kg_m2 == pytest.approx(137.09, abs=0.01)
    assert P.j_v_kg_m2 == pytest.approx(VehicleParams().j_v_kg_m2, rel=1e-12)
    assert P.driveline_params().j_v_kg_m2 == P.j_v_kg_m2
    heavy = dataclasses.replace(P, vehicle_mass_kg=1800.0)
    assert heavy.j_v_kg_m2 == pytest.approx(P.j_v_kg_m2 + 350.0 * 0.30**2, rel=1e-12)
    assert heavy.driveline_params().j_v_kg_m2 == heavy.j_v_kg_m2
    big_wheels = dataclasses.replace(P, wheel_radius_m=0.33)
    assert big_wheels.j_v_kg_m2 == pytest.approx(
        P.j_v_kg_m2 + 1450.0 * (0.33**2 - 0.30**2), rel=1e-12
    )
    # A scenario's [tcu] override updates the whole nominal model; J_v has no field of its own.
    sc = load_scenario("launch_flat", ["tcu.vehicle_mass_kg=1800.0"])
    assert sc.tcu.driveline_params().j_v_kg_m2 == heavy.j_v_kg_m2
    with pytest.raises(ScenarioError, match="j_v_kg_m2"):
        load_scenario("launch_flat", ["tcu.j_v_kg_m2=150.0"])


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"kisspoint_initial_mm": 6.5}, "kisspoint_initial_mm"),
        ({"ident": lambda: IdentParams(upper_mm=7.2)}, "ident.upper_mm"),
        ({"ident": lambda: IdentParams(upper_mm=6.5, x_cls_mm=6.4)}, "ident.upper_mm"),
        ({"mpc": lambda: MpcParams(dt_s=0.02)}, "mpc.dt_s"),
        ({"mpc": "not a table"}, "TcuParams.mpc must be a MpcParams"),
        ({"closed_margin_mm": 3.5}, "closed_margin_mm"),
        ({"close_rate_mm_s": -1.0}, "close_rate_mm_s"),
        ({"lock_detect_steps": 0}, "lock_detect_steps"),
        ({"lock_detect_steps": 2.5}, "lock_detect_steps"),
        ({"j_ef_kg_m2": math.nan}, "j_ef_kg_m2"),
        ({"engagement_time_min_s": 3.0}, "engagement_time_max_s"),
        ({"w_launch_engine_torque_rate": 0.0, "w_launch_engine_torque": 0.0}, "input_rate"),
        ({"mpc": lambda: MpcParams(control_horizon=20)}, "control_horizon"),
    ],
)
def test_bad_params_raise_naming_the_field(change, fragment):
    with pytest.raises(ValueError, match=fragment):
        dataclasses.replace(P, **{k: v() if callable(v) else v for k, v in change.items()})


def test_params_are_a_scenario_section():
    sc = load_scenario("launch_flat", ["tcu.kisspoint_initial_mm=4.0", "tcu.est_model=random_walk"])
    assert isinstance(sc.tcu, TcuParams)
    assert sc.tcu.kisspoint_initial_mm == 4.0 and sc.tcu.est_model is TorqueModel.RANDOM_WALK
    assert load_scenario("launch_uphill").tcu == TcuParams()
    nested = load_scenario(
        "launch_flat", ["tcu.mpc.prediction_horizon=12", "tcu.ident.window_samples=100"]
    )
    assert nested.tcu.mpc.prediction_horizon == 12 and nested.tcu.ident.window_samples == 100
    assert nested.tcu.mpc.control_horizon == MpcParams().control_horizon
    with pytest.raises(ScenarioError, match="tcu.no_such_key"):
        load_scenario("launch_flat", ["tcu.no_such_key=1"])
    with pytest.raises(ScenarioError, match="kisspoint_initial_mm"):
        load_scenario("launch_flat", ["tcu.kisspoint_initial_mm=9.0"])


def test_firmware_never_imports_can_or_the_rig():
    """firmware_sim is pure firmware logic: no python-can, no cantools, nothing from hil, no
    wall clock (the node that runs the firmware measures its step time)."""
    banned = ("can", "cantools", "hil", "time", "datetime")
    for path in sorted((ROOT / "firmware_sim").rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert name.split(".")[0] not in banned, f"{path.name} imports {name}"


def test_engaged_raises_the_capacity_at_a_bounded_rate_then_closes_at_the_close_rate():
    """In ENGAGED the clutch's capacity rises by at most the given step per step (a slip may
    remain when the TCU sees lock-up) until the map's full capacity, then the bearing ramps to
    the closed position at close_rate_mm_s (`firmware_sim.tcu.closing`)."""
    from firmware_sim.tcu.closing import close_command_mm
    from firmware_sim.tcu.clutch_map import clutch_torque_scalar_nm

    kiss, scale, x, step = 4.2, 1.1, 6.0, 2.5  # near x_cls the ramp's torque rises ~5 Nm/step
    cmds = [x]
    for _ in range(400):
        cmds.append(close_command_mm(cmds[-1], kiss, scale, P.clutch_map, P, step))
    capacity = np.array([clutch_torque_scalar_nm(c, kiss, 0.0, P.clutch_map, scale) for c in cmds])
    rise = np.diff(capacity)
    assert np.all(rise <= step + 1e-6) and np.all(rise[:50] > step - 1e-3), rise[:50]
    full = int(np.flatnonzero(np.asarray(cmds) >= P.clutch_map.x_cls_mm)[0])
    later = np.diff(cmds[full:])
    ramp = later[later > 0]
    assert np.allclose(ramp[:-1], P.close_rate_mm_s * P.dt_s), "then the close rate"
    assert 0.0 < ramp[-1] <= P.close_rate_mm_s * P.dt_s + 1e-12, "the last step to closed"
    assert cmds[-1] == pytest.approx(P.closed_position_mm)
    assert close_command_mm(P.closed_position_mm, kiss, scale, P.clutch_map, P, step) == (
        P.closed_position_mm
    )
