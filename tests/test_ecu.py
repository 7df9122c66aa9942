"""ECU firmware: limits, build-up rate and lag, request arbitration, idle/anti-stall control."""

import math
from dataclasses import replace

import numpy as np
import pytest

from firmware_sim.ecu import (
    EcuFirmware,
    EcuInputs,
    EcuParams,
    EcuState,
    TorqueRequestMode,
    driver_demand_nm,
    ecu_step,
)
from hil.plant import (
    ClutchParams,
    DriverParams,
    Plant,
    PlantInputs,
    PlantParams,
    friction_coefficient,
)

P = EcuParams()


def test_limits_and_rate_hold_for_any_input_sequence():
    rng = np.random.default_rng(7)
    state = EcuState.initial(P)
    prev = state.torque_actual_nm
    for _ in range(5000):
        inputs = EcuInputs(
            engine_speed_rad_s=float(rng.uniform(0.0, 700.0)),
            accel_pedal_pct=float(rng.uniform(0.0, 100.0)),
            torque_request_nm=float(rng.uniform(-500.0, 800.0)),
            request_mode=TorqueRequestMode(int(rng.integers(0, 3))),
            request_valid=bool(rng.integers(0, 2)),
        )
        state, out = ecu_step(P, state, inputs)
        t = out.engine_torque_actual_nm
        assert -73.0 <= t <= 320.0
        assert -73.0 <= out.torque_command_nm <= 320.0
        assert abs(t - prev) <= 20.0 + 1e-12, f"step change {t - prev}"
        prev = t


def test_build_up_is_rate_limited_then_a_first_order_lag():
    ecu = EcuFirmware(P)
    req = EcuInputs(
        engine_speed_rad_s=300.0,
        accel_pedal_pct=0.0,
        torque_request_nm=300.0,
        request_mode=TorqueRequestMode.OVERRIDE,
        request_valid=True,
    )
    torques = [ecu.state.torque_actual_nm]
    for _ in range(60):
        out = ecu.step(req)
        assert out.request_honoured and not out.idle_active
        torques.append(out.engine_torque_actual_nm)
    steps = np.diff(torques)
    assert np.allclose(steps[:10], 20.0)  # 20 Nm per 10 ms while the lag asks for more
    err = 300.0 - np.array(torques)
    tail = err[20:40]
    # in the lag region the error falls by exp(-dt / tau) per step
    assert np.allclose(tail[1:] / tail[:-1], math.exp(-0.01 / 0.02), rtol=1e-9)
    assert err[-1] < 0.01


def test_override_limit_and_timeout_arbitration():
    def one(pedal, speed, req, mode, valid, params=P):
        _, out = ecu_step(
            params,
            EcuState(torque_actual_nm=0.0),
            EcuInputs(
                engine_speed_rad_s=speed,
                accel_pedal_pct=pedal,
                torque_request_nm=req,
                request_mode=mode,
                request_valid=valid,
            ),
        )
        return out

    lag0 = replace(P, torque_lag_s=0.0, torque_rate_max_nm=1000.0)  # command = actual
    # OVERRIDE replaces the driver's demand
    out = one(80.0, 300.0, 40.0, TorqueRequestMode.OVERRIDE, True, lag0)
    assert out.engine_torque_actual_nm == 40.0 and out.request_honoured
    assert out.driver_torque_demand_nm == pytest.approx(driver_demand_nm(P, 80.0, 300.0))
    # LIMIT caps it ...
    out = one(100.0, 300.0, 150.0, TorqueRequestMode.LIMIT, True, lag0)
    assert out.driver_torque_demand_nm > 300.0 and out.engine_torque_actual_nm == 150.0
    # ... and leaves a smaller demand alone
    out = one(10.0, 300.0, 150.0, TorqueRequestMode.LIMIT, True, lag0)
    assert out.engine_torque_actual_nm == pytest.approx(out.driver_torque_demand_nm)
    # a timed-out request is ignored: the driver's demand
    out = one(80.0, 300.0, 40.0, TorqueRequestMode.OVERRIDE, False, lag0)
    assert out.engine_torque_actual_nm == pytest.approx(driver_demand_nm(P, 80.0, 300.0))
    assert not out.request_honoured
    # requests beyond the limits are clipped and then not reported as honoured
    out = one(0.0, 300.0, 500.0, TorqueRequestMode.OVERRIDE, True, lag0)
    assert out.engine_torque_actual_nm == 320.0 and not out.request_honoured


def test_idle_floor_does_not_fight_an_override_above_the_anti_stall_speed():
    lag0 = replace(P, torque_lag_s=0.0, torque_rate_max_nm=1000.0)
    state = EcuState(torque_actual_nm=0.0, idle_integrator_nm=5.0)
    below_idle = 75.0  # below idle (83.8) but above anti-stall (70)
    # without a request the idle floor lifts the closed-throttle drag at this speed
    _, out = ecu_step(lag0, state, EcuInputs(below_idle, 0.0))
    assert out.idle_active and out.engine_torque_actual_nm > 20.0
    # with OVERRIDE the TCU's (even negative) torque is applied unchanged
    _, out = ecu_step(
        lag0, state, EcuInputs(below_idle, 0.0, -30.0, TorqueRequestMode.OVERRIDE, True)
    )
    assert not out.idle_active and out.request_honoured
    assert out.engine_torque_actual_nm == -30.0
    # below the anti-stall speed the floor protects the engine even against the request
    _, out = ecu_step(lag0, state, EcuInputs(65.0, 0.0, -30.0, TorqueRequestMode.OVERRIDE, True))
    assert out.idle_active and not out.request_honoured
    assert out.engine_torque_actual_nm == pytest.approx(2.5 + 3.0 * (70.0 - 65.0) + 5.0)


def idle_run(load_nm, params=P, seconds=3.0, seed=5):
    """Engine idling (pedal 0), heavily braked car; at 1 s the clutch is put to a bearing
    position that loads the crank with ``load_nm`` (slipping against the held wheels)."""
    cp = ClutchParams()
    force = load_nm / (cp.n_pairs * cp.radius_m * friction_coefficient(84.0, cp))
    u = math.sqrt(1.0 - (1.0 - force / cp.cushion_force_max_n) ** 2)
    x = cp.kiss_point_mm + u * (cp.close_point_mm - cp.kiss_point_mm)
    plant = Plant(PlantParams(driver=DriverParams(launch_time_s=1e6, brake_hold_pct=100.0)), seed)
    ecu = EcuFirmware(params)
    t, w, tc = [], [], []
    for _ in range(round(seconds / 0.01)):
        o = plant.sample()
        e = ecu.step(EcuInputs(o.crank_speed_rad_s, o.accel_pedal_pct))
        plant.advance(PlantInputs(e.engine_torque_actual_nm, x if o.time_s >= 1.0 else 0.0))
        t.append(o.time_s)
        w.append(o.truth.engine_speed_rad_s)
        tc.append(o.truth.clutch_torque_nm)
    return np.array(t), np.array(w), np.array(tc), plant.sample().truth


@pytest.mark.parametrize("load_nm", [30.0, 60.0])
def test_idle_controller_recovers_the_engine_after_a_load_step(load_nm):
    t, w, tc, truth = idle_run(load_nm)
    assert np.all(np.abs(w[t < 1.0] - 83.8) < 1.5), "idle before the load step"
    assert tc[-1] == pytest.approx(load_nm, rel=0.01), "the clutch loads the crank"
    assert truth.wheel_held
    assert w.min() > 60.0, "no stall"
    assert w.min() < 83.8 - 0.1 * load_nm, "the load step is felt"
    settled = t >= 1.6
    assert np.all(np.abs(w[settled] - 83.8) < 2.0), "back at idle within 0.6 s"
    assert abs(w[t >= 2.5].mean() - 83.8) < 0.3, "no steady-state error (integral action)"


def test_without_idle_control_the_same_load_stalls_the_engine():
    no_idle = replace(P, idle_kp_nm_s_rad=0.0, idle_ki_nm_rad=0.0)
    _, w, _, truth = idle_run(30.0, params=no_idle)
    assert truth.stalled and w.min() < 60.0


def test_inputs_and_params_are_validated():
    with pytest.raises(ValueError, match="accel_pedal_pct"):
        EcuInputs(engine_speed_rad_s=80.0, accel_pedal_pct=120.0)
    with pytest.raises(ValueError, match="engine_speed_rad_s"):
        EcuInputs(engine_speed_rad_s=math.nan, accel_pedal_pct=0.0)
    with pytest.raises(ValueError, match="torque_request_nm"):
        EcuInputs(80.0, 0.0, math.nan, TorqueRequestMode.OVERRIDE, True)
    with pytest.raises(ValueError, match="request_mode"):
        EcuInputs(80.0, 0.0, 0.0, 7, True)  # type: ignore[arg-type]
    assert EcuInputs(80.0, 0.0, 0.0, 1, True).request_mode is TorqueRequestMode.OVERRIDE
    with pytest.raises(ValueError, match="torque_map_nm"):
        EcuParams(torque_map_nm=((0.0, 1.0),))
    with pytest.raises(ValueError, match="anti_stall_speed_rad_s"):
        EcuParams(anti_stall_speed_rad_s=90.0)


def test_driver_map_interpolates_and_clamps():
    # on grid points the map value itself; between them bilinear; outside clamped
    assert driver_demand_nm(P, 35.0, 150.0) == 100.0
    assert driver_demand_nm(P, 100.0, 300.0) == pytest.approx(320.0)
    mid = driver_demand_nm(P, 42.5, 200.0)
    corners = (100.0 + 80.0 + 160.0 + 150.0) / 4.0  # rows 35/50 %, columns 150/250 rad/s
    assert mid == pytest.approx(corners)
    assert driver_demand_nm(P, 0.0, 900.0) == -73.0
    assert driver_demand_nm(P, 0.0, -5.0) == 0.0


def test_lost_crank_speed_is_limp_home_without_wind_up():
    """A stale speed below idle must not wind the idle integrator up (the engine would race)."""
    params = EcuParams()
    fw = EcuFirmware(params)
    lost = EcuInputs(
        engine_speed_rad_s=80.0,  # the last speed read, below idle
        accel_pedal_pct=0.0,
        torque_request_nm=150.0,
        request_mode=TorqueRequestMode.OVERRIDE,
        request_valid=True,
        speed_valid=False,
    )
    outs = [fw.step(lost) for _ in range(300)]  # 3 s
    assert all(not o.speed_valid and not o.request_honoured and not o.idle_active for o in outs)
    assert max(o.engine_torque_actual_nm for o in outs) <= params.idle_torque_ff_nm + 1e-9
    assert fw.state.idle_integrator_nm == pytest.approx(0.0, abs=1e-6)
    assert outs[-1].engine_torque_actual_nm == pytest.approx(params.idle_torque_ff_nm, abs=0.01)
    # With the speed back, idle control and the request work again.
    back = fw.step(replace(lost, speed_valid=True, engine_speed_rad_s=100.0))
    assert back.speed_valid and back.torque_command_nm == pytest.approx(150.0)
