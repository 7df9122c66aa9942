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

from hil.plant.actuator import ActuatorLag, KissPointTracker
from hil.plant.clutch import ClutchTorques, cushion_force_n, lock_capacity_nm
from hil.plant.driveline import (
    DrivelineConstants,
    DrivelineState,
    EnergyLedger,
    StepLoads,
    integrate_step,
    kinetic_energy_j,
)
from hil.plant.driver import DriverCommand, DriverModel, DriverPhase
from hil.plant.params import PlantParams
from hil.plant.road import RoadLoad, road_load
from hil.plant.sensors import read_sensors
from hil.values import ClutchState

__all__ = ["ClutchState", "EnergyBalance", "Plant", "PlantInputs", "PlantOutputs", "PlantTruth"]


@dataclass(frozen=True)
class PlantInputs:
    """What the plant receives each frame (held over the frame)."""

    engine_torque_nm: float
    """The ECU's actual engine torque T_e."""
    throwout_cmd_mm: float
    """The TCU's throw-out bearing position command (clipped to the stroke)."""

    def __post_init__(self) -> None:
        for name in ("engine_torque_nm", "throwout_cmd_mm"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"PlantInputs.{name}={v!r}: must be a finite number")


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
        self._actuator = ActuatorLag(params.actuator, params.step_s)
        self._clutch_torques = ClutchTorques(params.clutch)
        self._steps_per_frame = params.steps_per_frame
        self._road_brake_pct = math.nan
        self._road = self._road_load(params.driver.brake_hold_pct)

    # ------------------------------------------------------------------ time and state
    @property
    def actuator(self) -> ActuatorLag:
        """The throwout actuator's model (a fault injection may put a faulty one in its place)."""
        return self._actuator

    @actuator.setter
    def actuator(self, model: ActuatorLag) -> None:
        self._actuator = model

    @property
    def time_s(self) -> float:
        return self._n_steps * self.params.step_s

    @property
    def driveline_state(self) -> DrivelineState:
        return self._state

    @property
    def energy(self) -> EnergyBalance:
        led = self._ledger
        return EnergyBalance(
            engine_work_j=led.engine_work_j,
            kinetic_initial_j=self._ke0,
            kinetic_j=kinetic_energy_j(
                self._c, self._state.engine_speed_rad_s, self._state.wheel_speed_rad_s
            ),
            engine_damping_j=led.engine_damping_j,
            driveline_damping_j=led.driveline_damping_j,
            clutch_slip_j=led.clutch_slip_j,
            rolling_j=led.rolling_j,
            brake_j=led.brake_j,
            aero_j=led.aero_j,
            grade_j=led.grade_j,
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
        return self._driver.update(self.time_s, self._state.wheel_held)

    # ------------------------------------------------------------------ frame interface
    def sample(self) -> PlantOutputs:
        """Sensor readings and truth at the current time (one call per frame)."""
        p = self.params
        st = self._state
        r = self._c.ratio
        we, ww = st.engine_speed_rad_s, st.wheel_speed_rad_s
        wc = r * ww
        drv = self._driver_now()
        load = self._road_load(drv.brake_pedal_pct)
        t_w = load.total_nm(ww)
        meas = read_sensors(
            p.noise,
            self._rng,
            crank_speed_rad_s=we,
            clutch_speed_rad_s=wc,
            wheel_speed_rad_s=ww,
            throwout_pos_mm=self._x_mm,
            load_torque_nm=t_w,
            road_slope_rad=self._slope,
        )
        kiss = self._kiss.kiss_point_mm
        if st.locked:
            cstate = ClutchState.LOCKED
        elif (
            cushion_force_n(self._x_mm, kiss, p.clutch.close_point_mm, p.clutch.cushion_force_max_n)
            > 0.0
        ):
            cstate = ClutchState.SLIPPING
        else:
            cstate = ClutchState.OPEN
        rw = p.vehicle.wheel_radius_m
        truth = PlantTruth(
            engine_speed_rad_s=we,
            clutch_speed_rad_s=wc,
            wheel_speed_rad_s=ww,
            slip_speed_rad_s=we - wc,
            throwout_pos_mm=self._x_mm,
            throwout_cmd_mm=self._x_cmd_mm,
            kiss_point_mm=kiss,
            clutch_torque_nm=self._tc_last,
            clutch_torque_mean_nm=self._tc_mean,
            clutch_capacity_nm=lock_capacity_nm(self._x_mm, kiss, p.clutch),
            clutch_state=cstate,
            wheel_held=st.wheel_held,
            engine_torque_nm=self._te_nm,
            vehicle_speed_m_s=rw * ww,
            vehicle_accel_m_s2=self._accel,
            load_torque_nm=t_w,
            road_slope_rad=self._slope,
            below_stall=self._below,
            stalled=self._stall_count > 0,
            stall_count=self._stall_count,
            first_stall_time_s=self._first_stall,
            min_engine_speed_rad_s=self._min_we,
            engagement_index=self._kiss.engagement,
            lockup_count=self._lockups,
            breakaway_count=self._breakaways,
            driver_phase=drv.phase,
            launch_index=drv.launch_index,
            energy=self.energy,
        )
        return PlantOutputs(
            time_s=self.time_s,
            crank_speed_rad_s=meas.crank_speed_rad_s,
            clutch_speed_rad_s=meas.clutch_speed_rad_s,
            wheel_speed_rad_s=meas.wheel_speed_rad_s,
            throwout_pos_meas_mm=meas.throwout_pos_mm,
            vehicle_speed_m_s=rw * meas.wheel_speed_rad_s,
            load_torque_nm=meas.load_torque_nm,
            road_slope_rad=meas.road_slope_rad,
            accel_pedal_pct=drv.accel_pedal_pct,
            brake_pedal_pct=drv.brake_pedal_pct,
            launch_request=drv.launch_request,
            truth=truth,
        )

    def advance(self, inputs: PlantInputs) -> None:
        """Integrate one frame at fixed steps with ``inputs`` held."""
        p = self.params
        h = p.step_s
        c = self._c
        te = float(inputs.engine_torque_nm)
        self._te_nm = te
        self._x_cmd_mm = x_cmd = min(
            max(float(inputs.throwout_cmd_mm), p.actuator.position_min_mm),
            p.actuator.position_max_mm,
        )
        actuator, kiss, driver, ledger = self._actuator, self._kiss, self._driver, self._ledger
        clutch_torques = self._clutch_torques
        st = self._state
        we, ww, locked, held = st.engine_speed_rad_s, st.wheel_speed_rad_s, st.locked, st.wheel_held
        x = self._x_mm
        k = self._n_steps
        n = self._steps_per_frame
        tc_sum = 0.0
        tc_last = 0.0
        v_start = p.vehicle.wheel_radius_m * ww
        for _ in range(n):
            road = self._road_load(driver.brake_pedal_pct(k * h, held))
            x1 = actuator.step(x, x_cmd)
            slip_nm, capacity_nm = clutch_torques(
                0.5 * (x + x1), we - c.ratio * ww, kiss.kiss_point_mm
            )
            we, ww, locked, held, tc_last, tc_mean, lockups, breakaways, _ = integrate_step(
                c, we, ww, locked, held, StepLoads(te, slip_nm, capacity_nm, road), h, ledger
            )
            x = x1
            kiss.update(x1)
            k += 1
            tc_sum += tc_mean
            self._lockups += lockups
            self._breakaways += breakaways
            self._check_stall(k * h, we)
        self._x_mm = x
        self._n_steps = k
        self._tc_last = tc_last
        self._state = DrivelineState(we, ww, locked, held)
        self._tc_mean = tc_sum / n
        self._accel = (p.vehicle.wheel_radius_m * ww - v_start) / p.frame_s  # the 10 ms mean
