"""The plant: engine crank, clutch, driveline, vehicle, road, actuator, sensors and driver.

``Plant(params, seed)``; per 10 ms frame the node calls ``sample()`` (sensor readings and truth
at the current time, noise from the plant's own seeded generator) and then
``advance(PlantInputs(...))``, which integrates the frame at 1 ms steps with the engine torque
and the throw-out command held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_sim._frozen import quick_init
from hil.plant.actuator import ActuatorLag, ActuatorModel, KissPointTracker
from hil.plant.clutch import ClutchTorques, cushion_force_n
from hil.plant.driveline import (
    DrivelineConstants,
    DrivelineState,
    EnergyLedger,
    StepLoads,
    integrate_step,
    kinetic_energy_j,
)
from hil.plant.driver import DriverCommand, DriverModel, DriverPhase
from hil.plant.params import NOMINAL_FRICTION_MU, PlantParams
from hil.plant.road import RoadLoad, road_load
from hil.plant.sensors import NormalDraws, SensorModel
from hil.plant.stepper import DrivelineStepper
from hil.protocol.values import ClutchState

# HIL_Truth's clutch states as module constants (an enum member read through its class is slow
# on Python 3.11)
_LOCKED, _SLIPPING, _OPEN = ClutchState.LOCKED, ClutchState.SLIPPING, ClutchState.OPEN
_isfinite = math.isfinite

__all__ = ["ClutchState", "EnergyBalance", "Plant", "PlantInputs", "PlantOutputs", "PlantTruth"]


@quick_init
@dataclass(frozen=True)
class PlantInputs:
    """What the plant receives each frame (held over the frame)."""

    engine_torque_nm: float
    """The ECU's actual engine torque T_e."""
    throwout_cmd_mm: float
    """The TCU's throw-out bearing position command (clipped to the stroke)."""

    def __post_init__(self) -> None:
        te, cmd = self.engine_torque_nm, self.throwout_cmd_mm
        if type(te) is float and type(cmd) is float and _isfinite(te) and _isfinite(cmd):
            return  # the inputs of every frame: two finite floats
        for name in ("engine_torque_nm", "throwout_cmd_mm"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"PlantInputs.{name}={v!r}: must be a finite number")


@quick_init
@dataclass(frozen=True)
class EnergyBalance:
    """Energy terms [J] since the start of the run (see ``EnergyLedger``)."""

    engine_work_j: float
    kinetic_initial_j: float
    kinetic_j: float
    engine_damping_j: float
    driveline_damping_j: float
    clutch_slip_j: float
    rolling_j: float
    brake_j: float
    aero_j: float
    grade_j: float

    @property
    def losses_j(self) -> float:
        """Dissipation except the clutch: damping, rolling resistance, brake, aerodynamic."""
        return (
            self.engine_damping_j
            + self.driveline_damping_j
            + self.rolling_j
            + self.brake_j
            + self.aero_j
        )

    @property
    def residual_j(self) -> float:
        """engine work - (delta kinetic energy + losses + clutch slip + potential energy)."""
        return self.engine_work_j - (
            self.kinetic_j
            - self.kinetic_initial_j
            + self.losses_j
            + self.clutch_slip_j
            + self.grade_j
        )


@quick_init
@dataclass(frozen=True)
class PlantTruth:
    """True values, for evaluation, logs and the HIL_Truth frame (no firmware may read them)."""

    engine_speed_rad_s: float
    clutch_speed_rad_s: float
    wheel_speed_rad_s: float
    slip_speed_rad_s: float
    throwout_pos_mm: float
    throwout_cmd_mm: float
    kiss_point_mm: float
    clutch_torque_nm: float
    """T_fc in the last 1 ms step (signed; positive engine -> wheels)."""
    clutch_torque_mean_nm: float
    """T_fc averaged over the last frame."""
    clutch_capacity_nm: float
    """n R mu F_fc(x_to): what the clutch could hold locked at the current position."""
    clutch_state: ClutchState
    wheel_held: bool
    engine_torque_nm: float
    """T_e applied over the last frame."""
    vehicle_speed_m_s: float
    vehicle_accel_m_s2: float
    """Mean over the last frame (10 ms): (v(t_k) - v(t_k-1)) / frame, 0 before the first; its
    difference over a frame is the jerk. The one definition: HIL_Truth.VehicleAccel and the
    closed loop's launch metrics both use it."""
    load_torque_nm: float
    road_slope_rad: float
    below_stall: bool
    """The engine speed is below the stall speed now."""
    stalled: bool
    """The engine speed has been below the stall speed at some time of the run (latched)."""
    stall_count: int
    first_stall_time_s: float
    """Time of the first stall (NaN if none)."""
    min_engine_speed_rad_s: float
    engagement_index: int
    lockup_count: int
    breakaway_count: int
    driver_phase: DriverPhase
    launch_index: int
    energy: EnergyBalance
    position_m: float
    """Travelled since the start: R_w w_w integrated by the trapezoid rule per frame (a held
    wheel, w_w == 0, does not move; negative: rolled back)."""
    friction_scale: float
    """The clutch's friction coefficient mu over the TCU's nominal one (`NOMINAL_FRICTION_MU`):
    the friction scale a learning TCU should find."""
    vehicle_mass_kg: float
    """The vehicle's mass: what the TCU's mass estimate should find."""


@quick_init
@dataclass(frozen=True)
class PlantOutputs:
    """Sensor readings (with noise, saturated to the sensor ranges), driver pedals, truth."""

    time_s: float
    crank_speed_rad_s: float
    clutch_speed_rad_s: float
    wheel_speed_rad_s: float
    throwout_pos_meas_mm: float
    vehicle_speed_m_s: float
    load_torque_nm: float
    """T_w of (8) at the current speed and brake (the MPC's measured disturbance)."""
    road_slope_rad: float
    accel_pedal_pct: float
    brake_pedal_pct: float
    launch_request: bool
    truth: PlantTruth


class Plant:
    """Fixed-step (``params.step_s``) model advanced in frames of ``params.frame_s``."""

    def __init__(self, params: PlantParams, seed: int) -> None:
        if not isinstance(seed, int | np.integer) or isinstance(seed, bool):
            raise ValueError(f"seed={seed!r}: must be an int")
        self.params = params
        self._rng = np.random.default_rng(int(seed))
        self._c = DrivelineConstants.from_params(params.vehicle, params.engine)
        self._state = DrivelineState(
            engine_speed_rad_s=params.engine.initial_speed_rad_s, wheel_speed_rad_s=0.0
        )
        self._x_mm = params.actuator.initial_position_mm
        self._x_cmd_mm = self._x_mm
        self._kiss = KissPointTracker(params.clutch)
        self._driver = DriverModel(params.driver)
        self._ledger = EnergyLedger()
        self._ke0 = kinetic_energy_j(self._c, self._state.engine_speed_rad_s, 0.0)
        self._n_steps = 0
        self._te_nm = 0.0
        self._tc_last = 0.0
        self._tc_mean = 0.0
        self._accel = 0.0
        self._lockups = 0
        self._breakaways = 0
        self._stall_count = 0
        self._first_stall = math.nan
        self._below = False
        self._min_we = self._state.engine_speed_rad_s
        self._check_stall(0.0, self._state.engine_speed_rad_s)
        self._slope = params.road.slope_rad
        self._actuator: ActuatorModel = ActuatorLag(params.actuator, params.step_s)
        self._clutch_torques = ClutchTorques(params.clutch)
        self._stepper = DrivelineStepper(self._c, params.step_s, self._ledger)
        self._open_mm = params.clutch.open_threshold_mm
        self._close_mm = params.clutch.close_point_mm
        self._sensors = SensorModel(params.noise)
        self._normals = NormalDraws(self._rng)
        self._n_r0 = self._clutch_torques.zero_slip_factor
        self._step_s = params.step_s
        self._wheel_radius_m = params.vehicle.wheel_radius_m
        self._stall_speed = params.engine.stall_speed_rad_s
        self._steps_per_frame = params.steps_per_frame
        self._road_brake_pct = math.nan
        self._road = self._road_load(params.driver.brake_hold_pct)
        self._position_m = 0.0
        self._friction_scale = params.clutch.mu / NOMINAL_FRICTION_MU

    # ------------------------------------------------------------------ time and state
    @property
    def actuator(self) -> ActuatorModel:
        """The throwout actuator's model (a fault injection may put a faulty one in its place)."""
        return self._actuator

    @actuator.setter
    def actuator(self, model: ActuatorModel) -> None:
        self._actuator = model

    @property
    def kiss_shift_mm(self) -> float:
        """The shift of the true kiss point from ``clutch.kiss_point_for`` (the ``kiss_shift``
        fault), for the current and every later engagement; 0 without."""
        return self._kiss.shift_mm

    @kiss_shift_mm.setter
    def kiss_shift_mm(self, delta_mm: float) -> None:
        self._kiss.shift(delta_mm)

    @property
    def kiss_point_mm(self) -> float:
        """The true kiss point now (of the current engagement, with its shift)."""
        return self._kiss.kiss_point_mm

    @property
    def time_s(self) -> float:
        return self._n_steps * self._step_s

    @property
    def energy(self) -> EnergyBalance:
        led = self._ledger
        c = self._c
        st = self._state
        return EnergyBalance(  # positional, in the order of the fields
            led.engine_work_j,
            self._ke0,  # kinetic_initial_j
            kinetic_energy_j(c, st.engine_speed_rad_s, st.wheel_speed_rad_s),  # kinetic_j
            led.engine_damping_j,
            led.driveline_damping_j,
            led.clutch_slip_j,
            led.rolling_j,
            led.brake_j,
            led.aero_j,
            led.grade_j,
        )

    def _check_stall(self, t: float, we: float) -> None:
        self._min_we = min(self._min_we, we)
        below = we < self.params.engine.stall_speed_rad_s
        if below and not self._below:
            self._stall_count += 1
            if math.isnan(self._first_stall):
                self._first_stall = t
        self._below = below

    def _road_load(self, brake_pedal_pct: float) -> RoadLoad:
        """The road load at this brake pedal (kept while the pedal does not move)."""
        if brake_pedal_pct != self._road_brake_pct:
            self._road = road_load(self.params.vehicle, self.params.road, brake_pedal_pct)
            self._road_brake_pct = brake_pedal_pct
        return self._road

    def _driver_now(self) -> DriverCommand:
        return self._driver.update(self._n_steps * self._step_s, self._state.wheel_held)

    # ------------------------------------------------------------------ frame interface
    def sample(self) -> PlantOutputs:
        """Sensor readings and truth at the current time (one call per frame)."""
        st = self._state
        we, ww = st.engine_speed_rad_s, st.wheel_speed_rad_s
        wc = self._c.ratio * ww
        x = self._x_mm
        drv = self._driver_now()
        t_w = self._road_load(drv.brake_pedal_pct).total_nm(ww)
        crank, clutch, wheel, throwout, load, slope = self._sensors.read(
            self._normals.take(), we, wc, ww, x, t_w, self._slope
        )
        kiss = self._kiss.kiss_point_mm
        clutch_p = self.params.clutch
        force = cushion_force_n(x, kiss, clutch_p.close_point_mm, clutch_p.cushion_force_max_n)
        if st.locked:
            cstate = _LOCKED
        else:
            cstate = _SLIPPING if force > 0.0 else _OPEN
        rw = self._wheel_radius_m
        truth = PlantTruth(  # positional, in the order of the fields (a third cheaper)
            we,  # engine_speed_rad_s
            wc,  # clutch_speed_rad_s
            ww,  # wheel_speed_rad_s
            we - wc,  # slip_speed_rad_s
            x,  # throwout_pos_mm
            self._x_cmd_mm,  # throwout_cmd_mm
            kiss,  # kiss_point_mm
            self._tc_last,  # clutch_torque_nm
            self._tc_mean,  # clutch_torque_mean_nm
            self._n_r0 * force,  # clutch_capacity_nm: `lock_capacity_nm`, F_fc of (2) once
            cstate,  # clutch_state
            st.wheel_held,  # wheel_held
            self._te_nm,  # engine_torque_nm
            rw * ww,  # vehicle_speed_m_s
            self._accel,  # vehicle_accel_m_s2
            t_w,  # load_torque_nm
            self._slope,  # road_slope_rad
            self._below,  # below_stall
            self._stall_count > 0,  # stalled
            self._stall_count,  # stall_count
            self._first_stall,  # first_stall_time_s
            self._min_we,  # min_engine_speed_rad_s
            self._kiss.engagement,  # engagement_index
            self._lockups,  # lockup_count
            self._breakaways,  # breakaway_count
            drv.phase,  # driver_phase
            drv.launch_index,  # launch_index
            self.energy,  # energy
            self._position_m,  # position_m
            self._friction_scale,  # friction_scale
            self.params.vehicle.mass_kg,  # vehicle_mass_kg
        )
        return PlantOutputs(  # positional, in the order of the fields
            self._n_steps * self._step_s,  # time_s
            crank,  # crank_speed_rad_s
            clutch,  # clutch_speed_rad_s
            wheel,  # wheel_speed_rad_s
            throwout,  # throwout_pos_meas_mm
            rw * wheel,  # vehicle_speed_m_s
            load,  # load_torque_nm
            slope,  # road_slope_rad
            drv.accel_pedal_pct,
            drv.brake_pedal_pct,
            drv.launch_request,
            truth,
        )

    def advance(self, inputs: PlantInputs) -> None:
        """Integrate one frame at fixed steps with ``inputs`` held (see `_steps`)."""
        p = self.params
        te = float(inputs.engine_torque_nm)
        self._te_nm = te
        self._x_cmd_mm = x_cmd = min(
            max(float(inputs.throwout_cmd_mm), p.actuator.position_min_mm),
            p.actuator.position_max_mm,
        )
        st = self._state
        v_start = p.vehicle.wheel_radius_m * st.wheel_speed_rad_s
        if self._stepper.road is not self._road:
            self._stepper.use_road(self._road)
        we, ww, locked, held, x, tc_last, tc_sum = self._steps(
            te, x_cmd, st.engine_speed_rad_s, st.wheel_speed_rad_s, st.locked, st.wheel_held
        )
        self._x_mm = x
        self._tc_last = tc_last
        self._state = DrivelineState(we, ww, locked, held)
        self._tc_mean = tc_sum / self._steps_per_frame
        v_end = p.vehicle.wheel_radius_m * ww
        self._accel = (v_end - v_start) / p.frame_s  # the 10 ms mean
        self._position_m += 0.5 * (v_start + v_end) * p.frame_s  # trapezoid over the frame

    def _steps(self, te, x_cmd, we, ww, locked, held):
        """The frame's 1 ms steps (actuator, kiss-point, clutch, driveline) on locals.

        Each driveline step is `integrate_step`, its common modes through `DrivelineStepper`;
        `ActuatorLag.step` and the open and closed clutch of `ClutchTorques` are written out
        (the same operations). Calls out only where something may change: the driver's brake
        (and then the road load), the kiss-point tracker, the stall check. Returns (w_e, w_w,
        locked, held, bearing position x_to, last T_fc, sum of the steps' mean T_fc).
        """
        h, k, x, n = self._step_s, self._n_steps, self._x_mm, self._steps_per_frame
        act, kiss, brake_at = self._actuator, self._kiss, self._driver.brake_pedal_pct
        clutch_torques, stepper = self._clutch_torques, self._stepper
        held_step, locked_step, slipping_step = stepper.held, stepper.locked, stepper.slipping
        lag = act.written_out(x_cmd) if type(act) is ActuatorLag else None
        if lag is not None:
            lo, hi, alpha, neg_move, max_move, cmd = lag
        kiss_mm, touched, open_mm = kiss.kiss_point_mm, kiss.touched, self._open_mm
        close_mm, closed_nm = self._close_mm, clutch_torques.closed_capacity_nm
        stall_speed, min_we, below = self._stall_speed, self._min_we, self._below
        road, road_brake, ratio = self._road, self._road_brake_pct, self._c.ratio
        steady_brake = self._driver.steady_brake_pct(k * h, (k + n - 1) * h)
        steady = steady_brake is not None
        brake = 0.0 if steady_brake is None else steady_brake  # not steady: each step's
        tc_sum = tc_last = 0.0
        for _ in range(n):
            if not steady:
                brake = brake_at(k * h, held)
            if brake != road_brake:
                road, road_brake = self._road_load(brake), brake
                stepper.use_road(road)
            if lag is not None:
                move = alpha * (cmd - x)
                move = neg_move if move < neg_move else move
                move = max_move if max_move < move else move
                x1 = x + move
                x1 = lo if x1 < lo else x1
                x1 = hi if hi < x1 else x1
            else:
                x1 = act.step(x, x_cmd)
            slip = we - ratio * ww
            x_to = 0.5 * (x + x1)
            if x_to <= kiss_mm:  # open: `ClutchTorques` gives exactly zero
                slip_nm = capacity_nm = 0.0
            elif locked and x_to >= close_mm:  # closed; the slip torque only if needed below
                slip_nm, capacity_nm = None, closed_nm
            else:
                slip_nm, capacity_nm = clutch_torques(x_to, slip, kiss_mm)
            if locked:
                res = None if held else locked_step(we, ww, te, capacity_nm)
            else:
                assert slip_nm is not None  # deferred only for a closed, locked clutch
                res = (held_step if held else slipping_step)(we, ww, slip, te, slip_nm)
            if res is None:
                if slip_nm is None:
                    slip_nm = clutch_torques(x_to, slip, kiss_mm)[0]
                we, ww, locked, held, tc_last, tc_mean = self._general_step(
                    we, ww, locked, held, StepLoads(te, slip_nm, capacity_nm, road)
                )
            else:
                we, ww, tc_last = res
                tc_mean = (0.0 + tc_last * h) / h  # integrate_step's mean over its one piece
            x = x1
            if x1 > kiss_mm:  # `KissPointTracker.update`, called where it changes something
                if not touched:
                    kiss.update(x1)
                    touched = True
            elif touched and x1 <= open_mm:
                kiss.update(x1)
                kiss_mm, touched = kiss.kiss_point_mm, False
            k += 1
            tc_sum += tc_mean
            if we < min_we or (we < stall_speed) is not below:
                self._check_stall(k * h, we)  # a new minimum, or the engine crossed the stall speed
                min_we, below = self._min_we, self._below
        self._n_steps = k
        return we, ww, locked, held, x, tc_last, tc_sum

    def _general_step(self, we, ww, locked, held, loads: StepLoads):
        """`integrate_step` over one step, counting its lock-ups and break-aways."""
        we, ww, locked, held, tc_last, tc_mean, lockups, breakaways, _ = integrate_step(
            self._c, we, ww, locked, held, loads, self._step_s, self._ledger
        )
        self._lockups += lockups
        self._breakaways += breakaways
        return we, ww, locked, held, tc_last, tc_mean
