"""The Plant as a whole: actuator, sensors, seeds, kiss-point drift, energy, open-loop launches."""

import math

import numpy as np
import pytest

from hil.plant import (
    ActuatorParams,
    ClutchParams,
    ClutchState,
    DriverParams,
    DriverPhase,
    EngineParams,
    KissPointTracker,
    NoiseParams,
    Plant,
    PlantInputs,
    PlantParams,
    RoadParams,
    VehicleParams,
    actuator_step,
    cushion_force_n,
)
from hil.plant.sensors import SensorModel, SensorReadings
from hil.run.openloop import run_open_loop
from hil.scenario.load import load_scenario


def read_sensors(
    noise: NoiseParams,
    rng: np.random.Generator,
    *,
    crank_speed_rad_s: float,
    clutch_speed_rad_s: float,
    wheel_speed_rad_s: float,
    throwout_pos_mm: float,
    load_torque_nm: float,
    road_slope_rad: float,
) -> SensorReadings:
    """One reading of every sensor (`SensorModel.read`, the plant's path), drawing six standard
    normals in a fixed order: the readings of one step, for the tests."""
    return SensorReadings(
        *SensorModel(noise).read(
            rng.standard_normal(6).tolist(),
            crank_speed_rad_s,
            clutch_speed_rad_s,
            wheel_speed_rad_s,
            throwout_pos_mm,
            load_torque_nm,
            road_slope_rad,
        )
    )


QUIET = NoiseParams(
    crank_speed_std_rad_s=0.0,
    clutch_speed_std_rad_s=0.0,
    wheel_speed_std_rad_s=0.0,
    throwout_pos_std_mm=0.0,
)
NO_LAUNCH = DriverParams(launch_time_s=1e6)


# ----------------------------------------------------------------------------- actuator
def test_actuator_small_step_is_a_first_order_lag():
    p = ActuatorParams(time_constant_s=0.02, rate_limit_mm_s=200.0)
    x = 0.0
    for k in range(1, 101):
        x = actuator_step(x, 0.5, p, 0.001)
        expected = 0.5 * (1.0 - math.exp(-k * 0.001 / 0.02))
        assert x == pytest.approx(expected, rel=1e-12), f"step {k}"


def test_actuator_large_step_is_rate_limited_then_lags_and_clips_to_the_stroke():
    p = ActuatorParams(time_constant_s=0.02, rate_limit_mm_s=200.0)
    xs = [0.0]
    for _ in range(200):
        xs.append(actuator_step(xs[-1], 15.0, p, 0.001))  # command beyond the stroke
    moves = np.diff(xs)
    assert np.all(moves <= 0.2 + 1e-12)  # 200 mm/s * 1 ms
    assert np.allclose(moves[:20], 0.2)  # rate-limited while alpha * error > 0.2 mm
    assert max(xs) <= 10.0 and xs[-1] == pytest.approx(10.0, abs=1e-3)
    # a command below the stroke is clipped to 0 mm: the lag approaches 0 and never passes it
    x, lows = 3.0, []
    for _ in range(300):
        x = actuator_step(x, -2.0, p, 0.001)
        lows.append(x)
    assert min(lows) >= 0.0 and x < 1e-4


def test_actuator_step_is_the_clipped_lag_of_its_docstring_bit_for_bit():
    """x += clip((clip(x_cmd) - x)(1 - exp(-h/tau)), -rate h, rate h), then clipped to the stroke."""
    p = ActuatorParams(time_constant_s=0.02, rate_limit_mm_s=200.0)
    h = 0.001
    alpha = -math.expm1(-h / p.time_constant_s)
    values = (-3.0, -0.0, 0.0, 1e-9, 0.1999, 0.2, 4.2, 9.9, 10.0, 12.0)
    for x in values:
        for cmd in values:
            move = min(max(alpha * (min(max(cmd, 0.0), 10.0) - x), -0.2), 0.2)
            expected = min(max(x + move, 0.0), 10.0)
            got = actuator_step(x, cmd, p, h)
            assert (got, math.copysign(1.0, got)) == (expected, math.copysign(1.0, expected))


# ----------------------------------------------------------------------------- sensors
def test_sensor_noise_has_the_configured_std_and_is_saturated():
    noise = NoiseParams(
        crank_speed_std_rad_s=0.5,
        clutch_speed_std_rad_s=2.0,
        wheel_speed_std_rad_s=0.05,
        throwout_pos_std_mm=0.02,
    )
    rng = np.random.default_rng(0)
    n = 5000
    reads = [
        read_sensors(
            noise,
            rng,
            crank_speed_rad_s=100.0,
            clutch_speed_rad_s=50.0,
            wheel_speed_rad_s=3.0,
            throwout_pos_mm=5.0,
            load_torque_nm=60.0,
            road_slope_rad=0.0,
        )
        for _ in range(n)
    ]
    for name, truth, std in (
        ("crank_speed_rad_s", 100.0, 0.5),
        ("clutch_speed_rad_s", 50.0, 2.0),
        ("wheel_speed_rad_s", 3.0, 0.05),
        ("throwout_pos_mm", 5.0, 0.02),
    ):
        err = np.array([getattr(r, name) for r in reads]) - truth
        assert abs(err.mean()) < 4 * std / math.sqrt(n), name
        assert err.std() == pytest.approx(std, rel=0.05), name
    assert all(r.load_torque_nm == 60.0 for r in reads)  # std 0: exact
    sat = read_sensors(
        QUIET,
        rng,
        crank_speed_rad_s=900.0,
        clutch_speed_rad_s=-80.0,
        wheel_speed_rad_s=70.0,
        throwout_pos_mm=12.0,
        load_torque_nm=0.0,
        road_slope_rad=0.0,
    )
    assert (
        sat.crank_speed_rad_s,
        sat.clutch_speed_rad_s,
        sat.wheel_speed_rad_s,
        sat.throwout_pos_mm,
    ) == (800.0, -50.0, 55.0, 10.5)


def test_same_seed_same_run_other_seed_other_noise():
    a = run_open_loop(load_scenario("launch_flat", ["run.duration_s=3.5"]))
    b = run_open_loop(load_scenario("launch_flat", ["run.duration_s=3.5"]))
    c = run_open_loop(load_scenario("launch_flat", ["run.duration_s=3.5", "run.seed=99"]))
    assert a.traces.keys() == b.traces.keys()
    for key in a.traces:
        assert np.array_equal(a.traces[key], b.traces[key], equal_nan=True), key
    assert not np.array_equal(a.traces["crank_speed_rad_s"], c.traces["crank_speed_rad_s"])


def test_changing_one_noise_std_leaves_the_other_sensors_noise_unchanged():
    def crank_noise(wheel_std):
        noise = NoiseParams(wheel_speed_std_rad_s=wheel_std)
        plant = Plant(PlantParams(noise=noise, driver=NO_LAUNCH), seed=4)
        out = []
        for _ in range(50):
            o = plant.sample()
            out.append(o.crank_speed_rad_s - o.truth.engine_speed_rad_s)
            plant.advance(PlantInputs(engine_torque_nm=2.514, throwout_cmd_mm=0.0))
        return np.array(out)

    assert np.array_equal(crank_noise(0.05), crank_noise(0.5))


# ----------------------------------------------------------------------------- physics in the plant
def test_plant_slipping_launch_against_closed_form():
    """Fixed bearing (constant F_fc), beta = 0 (constant T_fc), constant T_e, flat, no air."""
    x = 5.5
    clutch = ClutchParams(beta_s_rad=0.0)
    params = PlantParams(
        clutch=clutch,
        actuator=ActuatorParams(initial_position_mm=x),
        road=RoadParams(air_density_kg_m3=0.0),
        noise=QUIET,
        driver=NO_LAUNCH,
    )
    plant = Plant(params, seed=0)
    te = 80.0
    for _ in range(50):
        plant.advance(PlantInputs(engine_torque_nm=te, throwout_cmd_mm=x))
    out = plant.sample()
    tfc = 2 * 0.11 * 0.40 * cushion_force_n(x, 4.2, 7.0, 4830.0)
    v, e = VehicleParams(), EngineParams()
    rolling = v.mass_kg * 9.81 * v.wheel_radius_m * 0.012
    t = 0.5

    def fo(w0, f, b, j):
        return f / b + (w0 - f / b) * math.exp(-b * t / j)

    assert out.truth.clutch_state is ClutchState.SLIPPING
    assert out.truth.clutch_torque_nm == pytest.approx(tfc, rel=1e-12)
    assert out.truth.engine_speed_rad_s == pytest.approx(
        fo(83.8, te - tfc, e.damping_nm_s_rad, e.inertia_kg_m2), rel=1e-8
    )
    # the wheel starts at once (r T_fc = 719 Nm > rolling 51 Nm) and follows (5)
    assert out.truth.wheel_speed_rad_s == pytest.approx(
        fo(0.0, v.total_ratio * tfc - rolling, v.b_v_nm_s_rad, v.j_v_kg_m2), rel=1e-8
    )


def test_braked_car_on_a_grade_stands_still_then_rolls_back_when_released():
    params = PlantParams(
        road=RoadParams(grade_pct=8.0),
        noise=QUIET,
        driver=DriverParams(
            launch_time_s=1.0, brake_hold_pct=30.0, brake_release_s=0.0, accel_pedal_pct=0.0
        ),
    )
    plant = Plant(params, seed=0)
    speeds, held = [], []
    for _ in range(300):  # clutch kept open: the launch only releases the brake
        o = plant.sample()
        speeds.append(o.truth.wheel_speed_rad_s)
        held.append(o.truth.wheel_held)
        plant.advance(PlantInputs(engine_torque_nm=2.5, throwout_cmd_mm=0.0))
    speeds = np.array(speeds)
    assert np.all(speeds[:100] == 0.0), "the braked car must not creep"
    assert all(held[1:100])
    assert speeds[-1] < -1.0, "released on 8 %, the car rolls back with the clutch open"
    # roll-back acceleration: J_v dw/dt = -m g R_w sin(phi) + m g R_w f cos(phi)
    v, rd = VehicleParams(), RoadParams(grade_pct=8.0)
    wt = v.mass_kg * 9.81 * v.wheel_radius_m
    accel = (-wt * math.sin(rd.slope_rad) + wt * 0.012 * math.cos(rd.slope_rad)) / v.j_v_kg_m2
    assert speeds[110] == pytest.approx(accel * 0.1, rel=0.02)


def test_kiss_point_changes_only_when_the_clutch_is_fully_open():
    tracker = KissPointTracker(ClutchParams(kiss_point_drift_mm=0.05))
    seq = [0.0, 3.0, 4.3, 6.0, 2.0, 1.5, 4.0, 1.0, 0.0, 5.0, 0.5]
    seen = []
    for x in seq:
        tracker.update(x)
        seen.append((tracker.engagement, round(tracker.kiss_point_mm, 9)))
    # engagement 0 until the touched clutch is back at <= 1.0 mm; 4.0 mm never touched 4.25
    assert seen == [
        (0, 4.2),
        (0, 4.2),
        (0, 4.2),
        (0, 4.2),
        (0, 4.2),
        (0, 4.2),
        (0, 4.2),
        (1, 4.25),
        (1, 4.25),
        (1, 4.25),
        (2, 4.3),
    ]


def test_repeated_launches_five_engagements_with_drift_no_negative_speed():
    res = run_open_loop(load_scenario("repeated_launches"))
    tr = res.traces
    lock_times = res.lockup_times_s()
    assert len(lock_times) == 5, f"lock-ups at {lock_times}"
    k = np.searchsorted(tr["time_s"], lock_times)
    assert list(tr["true_engagement_index"][k]) == [0, 1, 2, 3, 4]
    assert np.allclose(tr["true_kiss_point_mm"][k], [4.2, 4.25, 4.3, 4.35, 4.4])
    # the true kiss-point only changes while the bearing is fully open
    changes = np.flatnonzero(np.diff(tr["true_kiss_point_mm"]) != 0.0) + 1
    assert len(changes) == 4
    assert np.all(tr["true_throwout_pos_mm"][changes] <= 1.0)
    assert np.all(tr["true_clutch_torque_nm"][changes] == 0.0)
    # launch, drive, brake to a stop, stand, launch again
    phases = tr["true_driver_phase"]
    assert np.count_nonzero(np.diff(phases) != 0) >= 4 * 3 + 1
    standstill = phases == DriverPhase.STANDSTILL
    assert np.all(tr["true_wheel_speed_rad_s"][standstill] == 0.0)
    assert tr["true_wheel_speed_rad_s"].min() == 0.0
    assert not res.stalled
    assert res.final.truth.lockup_count == 5


# ----------------------------------------------------------------------------- energy
@pytest.mark.parametrize("scenario", ["launch_flat", "launch_uphill"])
def test_energy_balance_over_a_launch_closes(scenario):
    res = run_open_loop(load_scenario(scenario))
    e = res.final.truth.energy
    assert e.engine_work_j > 5e4
    assert e.clutch_slip_j > 1e3 and e.losses_j > 0.0
    # engine work = delta kinetic + losses + clutch slip dissipation + potential energy
    assert abs(e.residual_j) < 1e-9 * e.engine_work_j, f"residual {e.residual_j} J"
    tr = res.traces
    # independent check of two terms on the 10 ms traces (trapezoid, so ~1 % agreement)
    slip_work = np.trapezoid(
        tr["true_clutch_torque_mean_nm"][1:]
        * 0.5
        * (tr["true_slip_speed_rad_s"][1:] + tr["true_slip_speed_rad_s"][:-1]),
        dx=0.01,
    )
    assert slip_work == pytest.approx(e.clutch_slip_j, rel=0.02)
    v = VehicleParams()
    rd = RoadParams(grade_pct=8.0 if scenario == "launch_uphill" else 0.0)
    distance = np.trapezoid(res.traces["true_vehicle_speed_m_s"], dx=0.01)
    grade_work = v.mass_kg * 9.81 * math.sin(rd.slope_rad) * distance
    assert e.grade_j == pytest.approx(grade_work, rel=0.01, abs=1.0)


# ----------------------------------------------------------------------------- open-loop launches
def test_open_loop_launch_flat_gives_sensible_traces():
    res = run_open_loop(load_scenario("launch_flat"))
    tr = res.traces
    t = tr["time_s"]
    assert t[-1] == pytest.approx(8.49)
    assert not res.stalled
    locks = res.lockup_times_s()
    assert len(locks) == 1 and 0.8 < locks[0] - 2.0 < 2.0, f"lock-up at {locks}"
    assert res.final.truth.lockup_count == 1 and res.final.truth.breakaway_count == 0
    before = t < locks[0]
    slip = tr["true_slip_speed_rad_s"]
    assert np.all(slip[before] > 0.0)
    assert np.all(slip[~before] == 0.0)
    we = tr["true_engine_speed_rad_s"]
    assert we.min() > 75.0
    assert 120.0 < we[before].max() < 250.0  # flare
    assert np.all(np.abs(tr["true_clutch_torque_nm"]) <= 425.04 + 1e-9)
    assert np.all(tr["true_wheel_speed_rad_s"] >= 0.0)
    assert np.all(np.diff(tr["true_wheel_speed_rad_s"]) >= -1e-12)  # it only accelerates
    assert 5.0 < res.final.truth.vehicle_speed_m_s < 10.0
    # the vehicle speed sensor is R_w times the wheel speed sensor
    assert np.allclose(tr["vehicle_speed_m_s"], 0.30 * tr["wheel_speed_rad_s"])


def test_open_loop_hill_start_locks_without_stall():
    res = run_open_loop(load_scenario("launch_uphill"))
    assert not res.stalled
    assert len(res.lockup_times_s()) == 1
    tr = res.traces
    assert tr["true_road_slope_rad"][0] == pytest.approx(math.atan(0.08))
    assert np.all(tr["true_wheel_speed_rad_s"][tr["time_s"] < 2.0] == 0.0)  # brake held
    assert tr["true_wheel_speed_rad_s"][-1] > 15.0


def test_too_fast_engagement_stalls_the_engine_and_it_is_reported():
    res = run_open_loop(
        load_scenario("launch_flat", ["openloop.ramp_rate_mm_s=100.0", "run.duration_s=3.5"])
    )
    truth = res.final.truth
    assert truth.stalled
    assert truth.stall_count >= 1
    assert truth.min_engine_speed_rad_s < 60.0
    assert 2.0 < truth.first_stall_time_s < 2.2
    below = res.traces["true_below_stall"]
    assert below.any()
    assert res.traces["true_stalled"][-1]


def test_plant_inputs_are_validated():
    with pytest.raises(ValueError, match="engine_torque_nm"):
        PlantInputs(engine_torque_nm=math.nan, throwout_cmd_mm=0.0)
    with pytest.raises(ValueError, match="throwout_cmd_mm"):
        PlantInputs(engine_torque_nm=0.0, throwout_cmd_mm=math.inf)
    with pytest.raises(ValueError, match="seed"):
        Plant(PlantParams(), seed=1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="frame_s"):
        PlantParams(frame_s=0.0105)
