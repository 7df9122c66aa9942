"""The plant's written-out 1 ms loop equals its parts bit for bit.

`Plant.advance` keeps its state in locals, does the common driveline modes through
`DrivelineStepper` and writes the actuator, the clutch and the driver's brake out; each is
compared here, exactly (==, no tolerance), with the plain function it stands for.
"""

import math

import numpy as np
import pytest

from hil.plant import (
    ActuatorParams,
    ClutchParams,
    DrivelineConstants,
    DriverModel,
    DriverParams,
    EnergyLedger,
    EngineParams,
    KissPointTracker,
    Plant,
    PlantInputs,
    PlantParams,
    RoadLoad,
    RoadParams,
    StepLoads,
    VehicleParams,
    road_load,
)
from hil.plant.actuator import ActuatorLag
from hil.plant.clutch import clutch_torques_nm
from hil.plant.driveline import integrate_step
from hil.plant.sensors import NormalDraws
from hil.plant.stepper import DrivelineStepper
from hil.protocol.values import ClutchState

H = 0.001


def _ledger(rng) -> EnergyLedger:
    led = EnergyLedger()
    if rng.random() < 0.5:  # a fresh ledger: every bit of a step's booking shows
        return led
    for name in led.__slots__:
        setattr(led, name, float(rng.uniform(-1.0, 1.0)))
    return led


def _copy(led: EnergyLedger) -> EnergyLedger:
    out = EnergyLedger()
    for name, v in led.as_dict().items():
        setattr(out, name, v)
    return out


def _case(rng, c: DrivelineConstants, mode: str):
    """A state of `mode` and loads around it: some stay in the mode, some do not."""
    ww = 0.0 if mode == "held" else float(rng.choice([rng.uniform(-3.0, 60.0), 1e-4, -1e-4]))
    we = c.ratio * ww if mode == "locked" else float(rng.uniform(-20.0, 600.0))
    slip_nm = float(rng.choice([0.0, rng.uniform(0.0, 425.0)]))
    cap = slip_nm * float(rng.uniform(1.0, 2.5)) if mode != "locked" else float(rng.uniform(0, 500))
    road = RoadLoad(
        grade_nm=float(rng.uniform(-800.0, 800.0)),
        rolling_nm=float(rng.uniform(0.0, 80.0)),
        brake_nm=float(rng.choice([0.0, rng.uniform(0.0, 4000.0)])),
        aero_coefficient_nm_s2=float(rng.choice([0.0, 0.011])),
    )
    te = float(rng.uniform(-73.0, 320.0))
    return we, ww, mode == "locked", mode == "held", StepLoads(te, slip_nm, cap, road)


@pytest.mark.parametrize("b_e, b_g", [(0.03, 0.01), (0.0, 0.0), (0.5, 0.2)])
def test_stepper_is_integrate_step_bit_for_bit_or_declines(b_e, b_g):
    c = DrivelineConstants.from_params(
        VehicleParams(gearbox_damping_nm_s_rad=b_g), EngineParams(damping_nm_s_rad=b_e)
    )
    rng = np.random.default_rng(11)
    taken = {"held": 0, "locked": 0, "slipping": 0}
    declined = dict(taken)
    for i in range(1500):
        mode = ("held", "locked", "slipping")[i % 3]
        we, ww, locked, held, ld = _case(rng, c, mode)
        led0 = _ledger(rng)
        fast_led, ref_led = _copy(led0), _copy(led0)
        stepper = DrivelineStepper(c, H, fast_led)
        stepper.use_road(ld.road)
        slip = we - c.ratio * ww
        if mode == "held":
            got = stepper.held(we, ww, slip, ld.engine_torque_nm, ld.clutch_slip_nm)
        elif mode == "locked":
            got = stepper.locked(we, ww, ld.engine_torque_nm, ld.clutch_capacity_nm)
        else:
            got = stepper.slipping(we, ww, slip, ld.engine_torque_nm, ld.clutch_slip_nm)
        ref = integrate_step(c, we, ww, locked, held, ld, H, ref_led)
        if got is None:
            declined[mode] += 1
            assert fast_led.as_dict() == led0.as_dict(), "declined after booking"
            continue
        taken[mode] += 1
        we1, ww1, tc = got
        assert ref == (we1, ww1, locked, held, tc, (0.0 + tc * H) / H, 0, 0, 1), (mode, i)
        assert fast_led.as_dict() == ref_led.as_dict(), (mode, i)
    for mode in taken:  # both outcomes happen in every mode
        assert taken[mode] > 100, (mode, taken, declined)
        assert declined[mode] > 10, (mode, taken, declined)


class _Stuck:
    """An actuator that stays where it is (as a stuck-actuator fault): not an ActuatorLag."""

    def step(self, position_mm: float, command_mm: float) -> float:  # noqa: ARG002
        return position_mm


def _actuator_of(params: PlantParams, frame: int):
    if 150 <= frame < 190:
        return _Stuck()
    if 190 <= frame < 260:
        return ActuatorLag(ActuatorParams(time_constant_s=0.06, rate_limit_mm_s=60.0), H)
    return ActuatorLag(params.actuator, params.step_s)


def _reference(params: PlantParams, inputs):
    """`Plant.advance` as the plain composition of its parts, frame by frame."""
    c = DrivelineConstants.from_params(params.vehicle, params.engine)
    h, n = params.step_s, params.steps_per_frame
    we, ww, locked, held = params.engine.initial_speed_rad_s, 0.0, False, False
    x, k, lockups, breakaways, min_we = params.actuator.initial_position_mm, 0, 0, 0, we
    kiss, driver, led = KissPointTracker(params.clutch), DriverModel(params.driver), EnergyLedger()
    lo, hi = params.actuator.position_min_mm, params.actuator.position_max_mm
    out = []
    for frame, (te, cmd) in enumerate(inputs):
        act, x_cmd, tc_sum = _actuator_of(params, frame), min(max(cmd, lo), hi), 0.0
        for _ in range(n):
            brake = driver.update(k * h, held).brake_pedal_pct
            road = road_load(params.vehicle, params.road, brake)
            x1 = act.step(x, x_cmd)
            slip = we - c.ratio * ww
            slip_nm, cap = clutch_torques_nm(
                0.5 * (x + x1), slip, kiss.kiss_point_mm, params.clutch
            )
            we, ww, locked, held, tc_last, tc_mean, lu, ba, _ = integrate_step(
                c, we, ww, locked, held, StepLoads(te, slip_nm, cap, road), h, led
            )
            x = x1
            kiss.update(x1)
            k, tc_sum, lockups, breakaways = k + 1, tc_sum + tc_mean, lockups + lu, breakaways + ba
            min_we = min(min_we, we)
        out.append(
            (we, ww, locked, held, x, tc_last, tc_sum / n, kiss.kiss_point_mm, kiss.engagement)
            + (lockups, breakaways, min_we, tuple(led.as_dict().values()))
        )
    return out


def _plant_run(params: PlantParams, inputs):
    plant = Plant(params, 3)
    out = []
    for frame, (te, cmd) in enumerate(inputs):
        plant.actuator = _actuator_of(params, frame)
        plant.advance(PlantInputs(te, cmd))
        t = plant.sample().truth
        e = t.energy
        out.append(
            (t.engine_speed_rad_s, t.wheel_speed_rad_s, t.clutch_state is ClutchState.LOCKED)
            + (t.wheel_held, t.throwout_pos_mm, t.clutch_torque_nm, t.clutch_torque_mean_nm)
            + (t.kiss_point_mm, t.engagement_index, t.lockup_count, t.breakaway_count)
            + (t.min_engine_speed_rad_s,)
            + ((e.engine_work_j, e.engine_damping_j, e.driveline_damping_j, e.clutch_slip_j),)
        )
        out[-1] = out[-1][:-1] + (out[-1][-1] + (e.rolling_j, e.brake_j, e.aero_j, e.grade_j),)
    return out


@pytest.mark.parametrize(
    "params",
    [
        PlantParams(
            clutch=ClutchParams(kiss_point_drift_mm=0.05),
            road=RoadParams(grade_pct=10.0),
            driver=DriverParams(brake_hold_pct=40.0, n_launches=3, drive_s=1.2, standstill_s=0.3),
        ),
        PlantParams(
            road=RoadParams(grade_pct=-6.0),
            driver=DriverParams(n_launches=4, drive_s=1.0, standstill_s=0.2, brake_apply_s=0.0),
        ),
    ],
    ids=["uphill-braked", "downhill-steps"],
)
def test_plant_frames_are_the_plain_composition_of_their_parts(params):
    rng = np.random.default_rng(5)
    inputs, te = [], 60.0
    for frame in range(600):  # three engagements: ramps closing the clutch, then it opens
        phase = frame % 200
        te = float(rng.uniform(-73.0, 200.0)) if rng.random() < 0.2 else te
        cmd = min(10.5, 3.8 + 0.05 * phase) + float(rng.normal(0.0, 0.3)) if phase < 150 else 0.0
        inputs.append((te, cmd))
    got, want = _plant_run(params, inputs), _reference(params, inputs)
    for frame, (g, w) in enumerate(zip(got, want, strict=True)):
        assert g[:2] + g[3:] == w[:2] + w[3:], frame
        assert g[2] == w[2], frame
    assert want[-1][9] > 0 and want[-1][10] > 0 and want[-1][8] > 0  # lock-ups, break-aways


def test_driver_brake_fast_paths_are_transition_and_pedals():
    p = DriverParams(n_launches=3, drive_s=0.7, standstill_s=0.2, brake_release_s=0.15)
    fast, ref = DriverModel(p), DriverModel(p)
    rng = np.random.default_rng(2)
    held = False
    for k in range(4000):
        t = k * H
        held = bool(rng.random() < 0.5) if k % 50 == 0 else held
        steady = fast.steady_brake_pct(t, t + 9 * H)
        probe = DriverModel(p)
        probe.__dict__.update(ref.__dict__)
        ref._transition(t, held)
        want = ref._pedals(t)[1]
        assert fast.brake_pedal_pct(t, held) == want, k
        assert (fast.phase, fast.launch_index) == (ref.phase, ref.launch_index), k
        if steady is not None:  # the same brake for the next 10 steps, whatever the wheels do
            for j in range(10):
                probe._transition(t + j * H, not held)
                assert probe._pedals(t + j * H)[1] == steady, (k, j)
    assert fast.launch_index == 2


def test_normal_draws_are_one_standard_normal_draw_of_six_per_reading():
    draws, rng = NormalDraws(np.random.default_rng(9), block=7), np.random.default_rng(9)
    for _ in range(50):  # across several blocks
        assert draws.take() == rng.standard_normal(6).tolist()


def test_plant_noise_is_the_seeded_generators_six_normals_per_sample():
    params = PlantParams()
    plant, rng = Plant(params, 4), np.random.default_rng(4)
    stds = params.noise.stds()
    for _ in range(300):
        out = plant.sample()
        u = rng.standard_normal(6).tolist()
        assert out.crank_speed_rad_s == out.truth.engine_speed_rad_s + u[0] * stds[0]
        assert out.throwout_pos_meas_mm == min(
            max(out.truth.throwout_pos_mm + u[3] * stds[3], -0.5), 10.5
        )
        plant.advance(PlantInputs(30.0, 5.0))
    assert math.isfinite(out.wheel_speed_rad_s)
