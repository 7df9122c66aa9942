"""A launch that holds for the vehicle it is in (issue 19): the mass estimate against the
driveline's closed form and in the closed loop, the TCU's road load, the sensors' noise measured
online, the ECU's rev limiter on a locked driveline, and the launches the issue's goals name
(closed loop, quantised as on the bus: what `hil sim` gives frame by frame)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.ecu.firmware import EcuFirmware, EcuInputs
from firmware_sim.ecu.params import EcuParams
from firmware_sim.tcu.mass import MassParams, VehicleMassEstimator
from firmware_sim.tcu.noise import SpeedNoiseEstimator
from firmware_sim.tcu.params import TcuParams
from firmware_sim.values import TorqueRequestMode
from hil.analysis.metrics import estimate_error
from hil.run.closedloop import launch_metrics, run_closed_loop
from hil.scenario.load import load_scenario

P = TcuParams()
G = 9.81


def _estimator(**mass: float) -> VehicleMassEstimator:
    p = TcuParams(mass=MassParams(**mass)) if mass else P
    return p.mass_estimator()


def _drive(mass_kg: float, slope_rad: float, steps: int, wheel_noise: float = 0.0, seed: int = 1):
    """Samples of a locked driveline of true mass mass_kg pushed by a ramped engine torque:
    (4)+(5) integrated exactly at 1 ms, sampled every 10 ms (engine torque, crank speed,
    wheel speed), the road load of (8) with the TCU's nominal coefficients."""
    rng = np.random.default_rng(seed)
    dl = P.driveline_params(mass_kg)
    r, r_w, f = dl.total_ratio, P.wheel_radius_m, P.rolling_coefficient
    c_aero = 0.5 * 1.2 * 0.672 * r_w**3
    j_tot = dl.j_ef_kg_m2 * r * r + dl.j_v_kg_m2  # at the wheels, locked
    w_w, out = 1.0, []
    for k in range(steps):
        t_e = 60.0 + 0.4 * k  # a torque ramp
        out.append((t_e, r * w_w, w_w + wheel_noise * rng.standard_normal()))
        for _ in range(10):
            load = mass_kg * G * r_w * (math.sin(slope_rad) + f * math.cos(slope_rad))
            load += c_aero * w_w * w_w
            drive = r * (t_e - dl.b_e_nm_s_rad * r * w_w) - dl.b_g_nm_s_rad * r * r * w_w
            w_w += 0.001 * (drive - load) / j_tot
    return out


@pytest.mark.parametrize(("mass_kg", "slope_pct"), [(1160.0, 0.0), (1885.0, 0.0), (1885.0, 12.0)])
def test_the_mass_estimate_finds_the_mass_of_the_momentum_balance(mass_kg, slope_pct):
    """Exact samples of (4)+(5): from the nominal 1450 kg the estimate ends within 0.5 % of the
    mass after 20 windows (the prior's pull is what is left) and its standard deviation falls
    below 2 %; the MPC's model is then the nearest 5 % step."""
    est = _estimator()
    slope = math.atan(slope_pct / 100.0)
    for t_e, w_e, w_w in _drive(mass_kg, slope, 201):
        est.step(True, t_e, w_e, w_w, slope)
    assert est.mass_kg == pytest.approx(mass_kg, rel=5e-3)
    assert est.std_kg < 0.02 * mass_kg and est.windows == 20
    step = 0.05 * P.vehicle_mass_kg
    assert est.model_mass_kg == pytest.approx(
        P.vehicle_mass_kg + step * round((est.mass_kg - P.vehicle_mass_kg) / step)
    )


def test_the_mass_estimate_takes_no_window_braking_standing_or_with_a_frame_missing():
    est = _estimator()
    samples = _drive(1885.0, 0.0, 60)
    for i, (t_e, w_e, w_w) in enumerate(samples):
        est.step(i % 7 != 3, t_e, w_e, w_w, 0.0)  # every window has an unusable frame
    assert est.windows == 0 and est.mass_kg == P.vehicle_mass_kg
    for t_e, w_e, _ in samples:
        est.step(True, t_e, w_e, 0.3, 0.0)  # a wheel below moving_speed_rad_s: standing
    assert est.windows == 0
    est.step(True, math.nan, 100.0, 5.0, 0.0)  # a non-finite value: no exception
    assert est.windows == 0


def test_a_noisy_wheel_sensor_leaves_the_estimate_within_2_percent():
    for seed in (1, 2, 3):
        est = _estimator()
        for t_e, w_e, w_w in _drive(1885.0, 0.0, 150, wheel_noise=0.03, seed=seed):
            est.step(True, t_e, w_e, w_w, 0.0)
        assert est.mass_kg == pytest.approx(1885.0, rel=0.02), seed


def test_the_road_load_is_the_tcu_s_own_and_the_hold_leans_to_the_heavier_car():
    est = _estimator()
    hold = est.road_load_nm(0.0, 0.08)
    lean = P.vehicle_mass_kg + P.mass.hold_std_factor * est.std_kg
    assert hold == pytest.approx(lean * G * P.wheel_radius_m * math.sin(0.08))
    assert est.road_load_nm(5.0, 0.08) > est.road_load_nm(5.0, 0.0) > 0.0
    assert est.road_load_nm(-5.0, 0.0) < 0.0  # rolling backwards: the resistance pushes forward


def test_the_clutch_torque_step_is_the_jerk_in_the_lightest_car_allowed():
    est = _estimator()
    light = est.lower_mass_kg
    assert light == pytest.approx(P.vehicle_mass_kg * (1 - P.mass.prior_std_frac))
    step = est.torque_step_nm(10.0)
    j_v = est.inertia_kg_m2(light)
    jerk = step / P.dt_s * P.total_ratio / (j_v / P.wheel_radius_m)  # dT/dt r / (J_v / R_w)
    assert jerk == pytest.approx(10.0)


@pytest.mark.parametrize("sigma", [0.1, 0.6])
def test_the_noise_estimator_finds_a_sensor_s_noise_on_an_accelerating_speed(sigma):
    rng = np.random.default_rng(3)
    est = SpeedNoiseEstimator(0.2)
    for k in range(2000):
        speed = 100.0 + 3.0 * k + 0.001 * k * k  # 300 rad/s^2 and rising
        est.update(speed + sigma * rng.standard_normal())
    assert est.std == pytest.approx(sigma, rel=0.1)
    est.update(math.nan)  # a lost frame: the differences restart, nothing else
    assert est.std == pytest.approx(sigma, rel=0.1)


def test_the_noise_estimator_stays_within_its_factors_of_the_nominal():
    est = SpeedNoiseEstimator(0.2)
    for k in range(3000):
        est.update(float(k))  # no noise at all
    assert est.std == pytest.approx(0.1)  # half the nominal at least
    rng = np.random.default_rng(1)
    for _ in range(3000):
        est.update(5.0 * rng.standard_normal())
    assert est.std == pytest.approx(1.0)  # five times at most


def _ecu_on_a_locked_driveline(inertia_kg_m2: float, steps: int = 600):
    """The ECU at full pedal driving its crank through a locked first gear: J dw/dt = T - load."""
    ecu = EcuFirmware(EcuParams())
    w, out = 300.0, []
    for _ in range(steps):
        o = ecu.step(EcuInputs(engine_speed_rad_s=w, accel_pedal_pct=100.0))
        for _ in range(10):
            w += 0.001 * (o.engine_torque_actual_nm - 0.05 * w) / inertia_kg_m2
        out.append((w, o.engine_torque_actual_nm, o.rev_limit_active))
    return np.array(out)


@pytest.mark.parametrize("inertia", [0.2, 0.7, 1.0])  # clutch open, x0.8 and x1.3 locked
def test_the_rev_limiter_keeps_the_engine_at_600_at_a_bounded_torque_rate(inertia):
    run = _ecu_on_a_locked_driveline(inertia)
    speed, torque, active = run[:, 0], run[:, 1], run[:, 2]
    assert speed.max() <= 600.0
    assert np.all(np.abs(np.diff(torque)) <= 20.0 + 1e-9)  # the build-up's rate (12)
    if inertia > 0.5:  # locked: the soft ceiling's rate, no fuel cut
        assert np.max(-np.diff(torque)) <= EcuParams().rev_torque_rate_max_nm_s * 0.01 + 1e-9
        assert speed.max() > 580.0 and speed[-1] < 600.0
    assert active.any() and not active[speed < 400.0].any()


def test_the_fuel_cut_is_the_backstop_with_its_hysteresis():
    params = EcuParams()
    ecu = EcuFirmware(params)
    drag = []
    for w in (610.0, 605.0, 590.0, 585.0, 575.0):
        o = ecu.step(EcuInputs(w, 100.0, 250.0, TorqueRequestMode.OVERRIDE, True))
        drag.append((o.torque_command_nm, o.rev_limit_active))
    assert all(cmd < 0.0 and on for cmd, on in drag[:4])  # cut from 600 down to 580
    assert drag[4][0] > drag[3][0]  # below 580: the cut is off, the ceiling rises again


# -- closed loop (quantised) ------------------------------------------------------------------
def _run(name: str, overrides: list[str], seed: int = 1):
    trace = run_closed_loop(load_scenario(name, overrides), seed=seed, quantise=True)
    return trace, launch_metrics(trace)


@pytest.mark.parametrize(
    ("name", "overrides", "engagement_s"),
    [
        ("launch_flat", ["vehicle.mass_kg=1160"], 1.5),
        ("launch_flat", ["vehicle.mass_kg=1885"], 1.8),
        ("launch_uphill", ["vehicle.mass_kg=1885", "road.grade_pct=12"], 2.2),
        ("launch_uphill", ["road.grade_pct=16"], 2.5),
    ],
)
def test_a_launch_holds_for_the_vehicle_it_is_in(name, overrides, engagement_s):
    trace, (m,) = _run(name, overrides)
    assert not trace.stalled
    assert m.engagement_time_s <= engagement_s and m.max_jerk_m_s3 <= 10.0
    assert abs(m.slip_accel_at_lockup_rad_s2) <= 10.0 and m.rollback_m < 0.05
    assert abs(m.mass_error) < 0.02  # at lock-up + 1 s, from the nominal 1450 kg


def test_a_full_pedal_launch_keeps_the_engine_below_600_and_the_jerk_below_15():
    trace, (m,) = _run("launch_flat", ["driver.accel_pedal_pct=100", "vehicle.mass_kg=1160"])
    k0 = int(np.flatnonzero(trace.launch_request > 0.5)[0])
    jerk = np.abs(np.diff(trace.true_vehicle_accel_m_s2[k0:])) / trace.dt_s
    assert trace.true_engine_speed_rad_s.max() <= 600.0 and jerk.max() <= 15.0
    _, (m30,) = _run("launch_flat", [])
    assert m.engagement_time_s <= m30.engagement_time_s
    # the estimate: RMS within 2.5 Nm or 1.5 % of the peak clutch torque
    slipping = trace.true_clutch_state == 1
    est = estimate_error(trace.clutch_torque_estimate_nm, trace.true_clutch_torque_nm, slipping)
    peak = float(trace.true_clutch_torque_nm[slipping].max())
    assert est.rms_nm <= max(2.5, 0.015 * peak)


def test_later_launches_know_the_mass():
    _, launches = _run("repeated_launches", ["vehicle.mass_kg=1885", "run.duration_s=20.0"], 2)
    assert len(launches) >= 3
    assert all(abs(m.mass_error) <= 0.05 for m in launches[1:])
    assert all(m.engagement_time_s <= 1.5 and m.max_jerk_m_s3 <= 10.0 for m in launches[1:])
    assert launches[-1].mass_std_kg < launches[0].mass_std_kg


def test_the_tcu_does_not_read_the_plant_s_load_torque():
    """A noisy and biased PLANT_Vehicle.LoadTorque changes nothing the TCU does (the sensors
    draw the same normals whatever their std): its road load is its own."""
    plain, _ = _run("launch_flat", ["run.duration_s=4.0"])
    biased, _ = _run(
        "launch_flat",
        ["run.duration_s=4.0", "noise.load_torque_std_nm=30", "noise.load_torque_offset_nm=100"],
    )
    for name in ("throwout_cmd_mm", "torque_request_nm", "vehicle_mass_kg", "state"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(biased, name), err_msg=name)
