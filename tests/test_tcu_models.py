"""The TCU's own models besides the MPC: the clutch-torque increment from the actuator
(`firmware_sim.tcu.clutch_dynamics`), the plan's input feed-forward
(`firmware_sim.tcu.feedforward`) and the wheel-speed observer (`firmware_sim.tcu.wheel_observer`),
and the run figures of `hil.analysis.metrics` built on the estimate and the requests."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from firmware_sim.tcu.clutch_dynamics import ActuatorModelParams, ClutchTorquePredictor
from firmware_sim.tcu.clutch_map import ClutchMapParams, clutch_torque_nm
from firmware_sim.tcu.driveline_model import DrivelineParams, continuous_matrices
from firmware_sim.tcu.feedforward import InputFeedForward
from firmware_sim.tcu.mpc_params import MpcParams
from firmware_sim.tcu.params import TcuParams
from firmware_sim.tcu.references import plan_launch
from firmware_sim.tcu.wheel_observer import WheelObserverParams, WheelSpeedObserver
from hil.analysis.metrics import estimate_error, request_figures

CLUTCH = ClutchMapParams()
DT = 0.01


def _bearing(command_mm, x0, tau=0.02, rate=200.0, h=1e-4):
    """The plant's actuator (first order, rate limited) integrated finely over one frame:
    the mean map torque needs the positions, so return them."""
    n = round(DT / h)
    xs, x = np.empty(n), x0
    a = -math.expm1(-h / tau)
    for i in range(n):
        move = min(max(a * (command_mm - x), -rate * h), rate * h)
        xs[i] = x + 0.5 * move
        x += move
    return x, xs


@pytest.mark.parametrize("slip", [80.0, -30.0])
def test_increment_is_the_change_of_the_mean_map_torque_with_the_sign_of_the_slip(slip):
    pred = ClutchTorquePredictor(ActuatorModelParams(), CLUTCH, DT)
    kiss = 4.2
    assert pred.observe(5.0) == 5.0
    x_true, last = 5.0, np.full(100, 5.0)
    for command in (5.0, 5.6, 5.6, 5.3, 5.3):
        u = pred.increment_nm(command, kiss, slip)
        x_true, frame = _bearing(command, x_true)
        change = float(
            np.mean(clutch_torque_nm(frame, kiss, abs(slip), CLUTCH))
            - np.mean(clutch_torque_nm(last, kiss, abs(slip), CLUTCH))
        )
        last = frame
        assert u == pytest.approx(math.copysign(1.0, slip) * change, abs=0.15), command
        pred.observe(x_true)
    # a rising command raises the torque: positive for a positive slip, negative otherwise
    pred.observe(x_true)
    assert math.copysign(1.0, pred.increment_nm(6.0, kiss, slip)) == math.copysign(1.0, slip)
    # a locked clutch (slip below slip_min_rad_s) is not the map's: no increment
    assert pred.increment_nm(6.5, kiss, 0.5) == 0.0


def test_increment_never_raises_on_bad_values():
    pred = ClutchTorquePredictor(ActuatorModelParams(), CLUTCH, DT)
    assert pred.increment_nm(math.nan, 4.2, 50.0) == 0.0
    assert math.isnan(pred.observe(math.nan)) and pred.observe("x") != pred.observe("x")
    assert pred.increment_nm(5.0, 4.2, 50.0) == 0.0  # starts at the command: no change yet
    assert pred.increment_nm(5.0, 8.0, 50.0) == 0.0  # kiss-point beyond x_cls
    with pytest.raises(ValueError, match="position_gain"):
        ActuatorModelParams(position_gain=1.5)


def test_feedforward_keeps_the_nominal_model_on_the_plan():
    """u_ff along the plan, applied to the continuous model (4)-(5), reproduces the plan's
    speeds (no tracking error to correct)."""
    p = TcuParams()
    driveline = p.driveline_params()
    plan = plan_launch(p, 0.0, 30.0, 83.8, 0.0, clutch_start_time_s=0.0)
    ff = InputFeedForward(driveline, p.mpc)
    load = 20.0
    t = np.arange(0.0, 1.3, 1e-3)
    u = ff.targets(plan, t, load)
    assert np.all(u[:, 1] >= 0.0) and u[10, 1] > 0.0
    a_c, b_c = continuous_matrices(driveline)
    r_e, r_c = plan.references(t)
    x0 = np.array([r_e[0], r_c[0] / driveline.total_ratio])
    system = scipy.signal.StateSpace(a_c, b_c, np.eye(2), np.zeros((2, 3)))
    inputs = np.column_stack([u, np.full(t.size, load)])
    _, y, _ = scipy.signal.lsim(system, inputs, t, X0=x0)
    assert np.max(np.abs(y[:, 0] - r_e)) < 0.5, "engine speed off the plan"
    assert np.max(np.abs(y[:, 1] * driveline.total_ratio - r_c)) < 0.5, "clutch speed off"
    # T_fc accelerates the vehicle against the load: in the linear part of the plan it is
    # (J_v a_w + T_w) / r plus the gearbox damping.
    k = np.searchsorted(t, 0.8)
    a_w = plan.clutch_accel_rad_s2 / driveline.total_ratio
    expected = (driveline.j_v_kg_m2 * a_w + load) / driveline.total_ratio
    assert u[k, 1] == pytest.approx(expected, rel=0.05)


def test_feedforward_is_clipped_to_the_bounds():
    p = TcuParams()
    plan = plan_launch(p, 0.0, 30.0, 83.8, 0.0, clutch_start_time_s=0.0)
    limits = MpcParams(engine_torque_max_nm=50.0)
    u = InputFeedForward(p.driveline_params(), limits).targets(plan, np.linspace(0, 1, 50), 0.0)
    assert np.max(u[:, 0]) <= 50.0 and np.min(u[:, 1]) >= 0.0


def test_wheel_observer_filters_the_sensor_noise_without_lag():
    """A vehicle accelerated by a known clutch torque: the observer's wheel speed is several
    times closer to the truth than the wheel sensor and does not lag the ramp."""
    driveline = DrivelineParams()
    params = WheelObserverParams()
    obs = WheelSpeedObserver(params, driveline, DT, standstill_rad_s=0.15)
    rng = np.random.default_rng(4)
    r, j_v = driveline.total_ratio, driveline.j_v_kg_m2
    n = 200
    torque = np.clip(np.arange(n) * 0.8, 0.0, 90.0)  # ramp, then held
    load = 30.0
    w = np.zeros(n)
    for k in range(1, n):  # (5) with b_g, exact enough at this step for the test
        w[k] = w[k - 1] + DT / j_v * (
            r * torque[k] - driveline.b_g_nm_s_rad * r * r * w[k - 1] - load
        )
    wheel = w + params.wheel_speed_noise_std_rad_s * rng.standard_normal(n)
    clutch = r * w + params.clutch_speed_noise_std_rad_s * rng.standard_normal(n)
    est = np.array([obs.update(wheel[k], clutch[k], torque[k], load) for k in range(n)])
    moving = w > 0.5
    err_obs = est[moving] - w[moving]
    err_raw = wheel[moving] - w[moving]
    rms_obs, rms_raw = np.sqrt(np.mean(err_obs**2)), np.sqrt(np.mean(err_raw**2))
    assert rms_obs < rms_raw / 3.0, (rms_obs, rms_raw)
    assert abs(np.mean(err_obs)) < 0.003, "no lag on the ramp"
    # standstill and missing data follow the measurement
    assert obs.update(0.05, 0.0, 10.0, load) == 0.05
    assert math.isnan(obs.update(math.nan, 1.0, 10.0, load))


def test_estimate_error_measures_rms_max_and_lag():
    rng = np.random.default_rng(1)
    t = np.arange(300) * DT
    truth = 60.0 * np.clip(t - 0.5, 0.0, 1.0) + 5.0 * np.sin(9.0 * t)
    slipping = (t > 0.4) & (t < 2.5)
    noisy = truth + rng.normal(0.0, 1.5, t.size)
    fig = estimate_error(noisy, truth, slipping)
    assert fig.lag_steps == 0 and fig.rms_nm == pytest.approx(1.5, rel=0.2)
    assert fig.max_nm == pytest.approx(np.max(np.abs(noisy - truth)[slipping]))
    assert fig.samples == int(slipping.sum())
    late = np.r_[np.zeros(3), noisy[:-3]]
    assert estimate_error(late, truth, slipping).lag_steps == 3
    assert estimate_error(noisy, truth, np.zeros(t.size, bool)) is None
    with pytest.raises(ValueError, match="one shape"):
        estimate_error(noisy[:-1], truth, slipping)


def test_request_figures_count_steps_and_bounds_of_active_requests_only():
    req = np.array([0.0, 15.0, 34.0, 55.5, 40.0, 330.0, 0.0, 100.0])
    mode = np.array([0, 1, 1, 1, 1, 1, 0, 1])
    fig = request_figures(req, mode)
    # steps between active neighbours: 19, 21.5, 15.5, 290; the jumps to/from mode 0 not
    assert fig.step_max_nm == pytest.approx(290.0) and fig.step_violations == 2
    assert fig.bound_violations == 1 and fig.active == 6


def test_node_phases_count_lost_and_doubled_steps_and_the_input_order():
    from hil.analysis.phase import node_phases

    frames = []
    for k in range(10):
        t0 = k * 0.01
        frames.append((t0, "HIL_Tick"))
        if k == 5:  # the TCU's frame of period 4 slipped past the tick, before the ECU's
            frames.append((t0 + 0.0001, "TCU_ClutchCmd"))
        frames.append((t0 + 0.002, "ECU_EngineStatus"))
        if k != 4:
            frames.append((t0 + 0.004, "TCU_ClutchCmd"))
    frames.append((0.1, "HIL_Tick"))
    figures = node_phases(frames)
    ecu, tcu = figures["ECU_EngineStatus"], figures["TCU_ClutchCmd"]
    assert (ecu.periods_without, ecu.periods_with_one, ecu.periods_with_more) == (0, 10, 0)
    assert ecu.phase_ms[1] == pytest.approx(2.0) and ecu.same_step_input_share is None
    assert (tcu.periods_without, tcu.periods_with_one, tcu.periods_with_more) == (1, 8, 1)
    assert tcu.phase_ms[1] == pytest.approx(4.0)
    assert tcu.same_step_input_share == pytest.approx(9 / 10)
