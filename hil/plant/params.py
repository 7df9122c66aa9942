"""Parameter sets of the plant (vehicle, clutch, actuator, engine crank, road, sensors, driver).

All dataclasses are frozen; units are in the field names (``_kg``, ``_m``, ``_mm``, ``_nm``,
``_rad_s``, ``_s`` ...) or stated in the docstrings. Nominal values are those of a compact car,
consistent with the paper's limits T_e in [-73, 320] Nm and T_fc <= 425 Nm. Every constructor
validates its values with the shared checks of `firmware_sim._checks` and raises
``ValueError`` naming the parameter and the bad value.

Each class also has the closed range of every physical value (``RANGES``, listed in its
docstring, checked first): wide enough for anything from a small city car to a loaded 40 t
truck with an AMT, narrow enough to refuse a typo (a mass of 1 kg or 1e30 kg, a noise of
1e9 rad/s) before it becomes a meaningless run.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields

from firmware_sim._checks import (
    require,
    require_count,
    require_fields_finite,
    require_ranges,
    with_ranges,
)
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.timebase import STEP_S

GRAVITY_M_S2 = 9.81
NOMINAL_FRICTION_MU: float = ClutchMapParams.mu
"""The friction coefficient the TCU's clutch map takes as nominal (`ClutchMapParams`' default,
0.40): the plant's truth states its friction as ``clutch.mu / NOMINAL_FRICTION_MU``, the
friction scale s that the TCU identifies (HIL_TruthVehicle.TrueFrictionScale)."""


_VEHICLE_RANGES = {
    "mass_kg": (300.0, 40_000.0),  # a light quadricycle to a loaded 40 t truck
    "wheel_radius_m": (0.15, 0.8),
    "wheel_inertia_kg_m2": (0.0, 500.0),  # every wheel and axle together
    "clutch_disc_inertia_kg_m2": (0.0, 2.0),
    "gear_input_inertia_kg_m2": (0.0, 2.0),
    "gear_output_inertia_kg_m2": (0.0, 5.0),
    "differential_inertia_kg_m2": (0.0, 10.0),
    "gear_ratio": (0.3, 20.0),  # first gear of a car (3-4) to a truck's crawler gear
    "final_drive_ratio": (1.0, 10.0),
    "gearbox_damping_nm_s_rad": (0.0, 10.0),
    "frontal_area_m2": (0.0, 15.0),
    "drag_coefficient": (0.0, 2.0),
    "brake_torque_max_nm": (0.0, 200_000.0),  # 0.8 g for 40 t on 0.5 m wheels: 157 kNm
}


@with_ranges(_VEHICLE_RANGES)
@dataclass(frozen=True)
class VehicleParams:
    """Vehicle and driveline (paper eqs. (5), (7), (8)); first gear engaged during the launch.

    The paper's J_v (7) has no separate mass term, so the vehicle mass enters the wheel inertia:
    J_w = ``wheel_inertia_kg_m2`` + m R_w^2.
    """

    mass_kg: float = 1450.0
    wheel_radius_m: float = 0.30
    wheel_inertia_kg_m2: float = 3.6
    """Rotating inertia of wheels and axles, without the vehicle mass term m R_w^2."""
    clutch_disc_inertia_kg_m2: float = 0.01  # J_c
    gear_input_inertia_kg_m2: float = 0.002  # J_g1
    gear_output_inertia_kg_m2: float = 0.02  # J_g2
    differential_inertia_kg_m2: float = 0.05  # J_d
    gear_ratio: float = 3.8  # r1 (first gear)
    final_drive_ratio: float = 3.9  # rd
    gearbox_damping_nm_s_rad: float = 0.01  # b_g, on the gearbox input side (see (5))
    frontal_area_m2: float = 2.1  # A
    drag_coefficient: float = 0.32  # C_x
    brake_torque_max_nm: float = 4000.0
    """Total brake torque at the wheels at 100 % brake pedal (T_brake of (8))."""

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        for name in (
            "mass_kg",
            "wheel_radius_m",
            "gear_ratio",
            "final_drive_ratio",
        ):
            require(
                getattr(self, name) > 0.0, f"VehicleParams.{name}", getattr(self, name), "be > 0"
            )
        for name in (
            "wheel_inertia_kg_m2",
            "clutch_disc_inertia_kg_m2",
            "gear_input_inertia_kg_m2",
            "gear_output_inertia_kg_m2",
            "differential_inertia_kg_m2",
            "gearbox_damping_nm_s_rad",
            "frontal_area_m2",
            "drag_coefficient",
            "brake_torque_max_nm",
        ):
            require(
                getattr(self, name) >= 0.0, f"VehicleParams.{name}", getattr(self, name), "be >= 0"
            )

    @property
    def total_ratio(self) -> float:
        """r1 rd: clutch-disc speed / wheel speed."""
        return self.gear_ratio * self.final_drive_ratio

    @property
    def j_w_kg_m2(self) -> float:
        """J_w = wheel inertia + m R_w^2."""
        return self.wheel_inertia_kg_m2 + self.mass_kg * self.wheel_radius_m**2

    @property
    def j_v_kg_m2(self) -> float:
        """J_v of eq. (7): everything behind the clutch disc, reduced to the wheels."""
        rd = self.final_drive_ratio
        r = self.total_ratio
        return (
            self.j_w_kg_m2
            + self.differential_inertia_kg_m2
            + self.gear_output_inertia_kg_m2 * rd**2
            + (self.gear_input_inertia_kg_m2 + self.clutch_disc_inertia_kg_m2) * r**2
        )

    @property
    def b_v_nm_s_rad(self) -> float:
        """Wheel-side viscous coefficient b_g (r1 rd)^2 of eq. (5)."""
        return self.gearbox_damping_nm_s_rad * self.total_ratio**2


_CLUTCH_RANGES = {
    "n_pairs": (1, 12),  # a single dry disc (2) to a multi-plate clutch
    "radius_m": (0.03, 0.4),
    "mu": (0.05, 1.0),  # organic facings 0.25-0.5, sintered up to 0.6
    "beta_s_rad": (0.0, 0.01),
    "mu_sat_min": (0.0, 1.0),
    "cushion_force_max_n": (100.0, 100_000.0),
    "kiss_point_mm": (0.0, 50.0),  # and within the actuator's stroke (`PlantParams`)
    "close_point_mm": (0.0, 50.0),
    "kiss_point_drift_mm": (-1.0, 1.0),  # per engagement
    "kiss_points_mm": (0.0, 50.0),  # every entry
    "open_threshold_mm": (0.0, 50.0),
}


@with_ranges(_CLUTCH_RANGES)
@dataclass(frozen=True)
class ClutchParams:
    """Dry clutch, paper eqs. (1)-(3), and the drift of its true kiss-point.

    Throw-out convention: x_to = 0 is open; the facings touch at the kiss-point x_cnt; the clutch
    is fully closed from x_cls on. The cushion force (2) is 0 below x_cnt and F_max above x_cls.
    Friction (3): R_mu = R sat(mu - beta |w_fc|) with sat(z) = min(max(z, mu_sat_min), mu), i.e.
    the friction coefficient falls with the slip speed but never below ``mu_sat_min`` and never
    above its static value ``mu`` (which is also the value used for the lock-up capacity).

    Kiss-point drift: engagement k (0, 1, 2, ...) uses ``kiss_points_mm[k]`` when that tuple is
    not empty (the last entry holds after it is exhausted), otherwise
    ``kiss_point_mm + k * kiss_point_drift_mm``. A new engagement starts when the bearing,
    having touched (true position above the kiss-point), is fully opened again
    (true position <= ``open_threshold_mm``); the new kiss-point takes effect at that instant,
    while the clutch is open, so the transmitted torque never jumps.
    """

    n_pairs: int = 2  # n, pairs of friction surfaces
    radius_m: float = 0.11  # R, equivalent radius of the friction surfaces
    mu: float = 0.40  # static (zero-slip) friction coefficient
    beta_s_rad: float = 2e-4  # beta, fall of the friction coefficient per rad/s of slip
    mu_sat_min: float = 0.20  # lower limit of sat() in (3)
    cushion_force_max_n: float = 4830.0  # F_max of (2): n R mu F_max = 425 Nm
    kiss_point_mm: float = 4.2  # true x_cnt of the first engagement
    close_point_mm: float = 7.0  # x_cls
    kiss_point_drift_mm: float = 0.0  # change of the true x_cnt per engagement
    kiss_points_mm: tuple[float, ...] = ()  # explicit true x_cnt per engagement (wins over drift)
    open_threshold_mm: float = 1.0  # bearing position counted as "fully open"

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        require(self.n_pairs >= 1, "ClutchParams.n_pairs", self.n_pairs, "be >= 1")
        require(self.radius_m > 0.0, "ClutchParams.radius_m", self.radius_m, "be > 0")
        require(0.0 < self.mu <= 1.5, "ClutchParams.mu", self.mu, "be in (0, 1.5]")
        require(self.beta_s_rad >= 0.0, "ClutchParams.beta_s_rad", self.beta_s_rad, "be >= 0")
        require(
            0.0 <= self.mu_sat_min <= self.mu,
            "ClutchParams.mu_sat_min",
            self.mu_sat_min,
            f"be in [0, mu={self.mu}]",
        )
        require(
            self.cushion_force_max_n > 0.0,
            "ClutchParams.cushion_force_max_n",
            self.cushion_force_max_n,
            "be > 0",
        )
        require(
            self.open_threshold_mm >= 0.0,
            "ClutchParams.open_threshold_mm",
            self.open_threshold_mm,
            "be >= 0",
        )
        for k, x in enumerate(self.kiss_points_mm or (self.kiss_point_mm,)):
            name = (
                f"ClutchParams.kiss_points_mm[{k}]"
                if self.kiss_points_mm
                else ("ClutchParams.kiss_point_mm")
            )
            require(
                self.open_threshold_mm < x < self.close_point_mm,
                name,
                x,
                f"lie in (open_threshold_mm={self.open_threshold_mm}, "
                f"close_point_mm={self.close_point_mm})",
            )
        self.kiss_point_for(0)  # validates kiss_point_mm in the drift case too

    @property
    def capacity_max_nm(self) -> float:
        """n R mu F_max: the torque the fully closed clutch can hold locked (425 Nm nominal)."""
        return self.n_pairs * self.radius_m * self.mu * self.cushion_force_max_n

    def kiss_point_for(self, engagement: int) -> float:
        """True kiss-point [mm] of engagement ``engagement`` (0-based)."""
        require_count("engagement", engagement, 0)
        if self.kiss_points_mm:
            x = self.kiss_points_mm[min(engagement, len(self.kiss_points_mm) - 1)]
        else:
            x = self.kiss_point_mm + engagement * self.kiss_point_drift_mm
        require(
            self.open_threshold_mm < x < self.close_point_mm,
            "ClutchParams.kiss_point_drift_mm",
            self.kiss_point_drift_mm,
            f"keep the kiss-point of engagement {engagement} ({x:.4f} mm) in "
            f"(open_threshold_mm={self.open_threshold_mm}, close_point_mm={self.close_point_mm})",
        )
        return x


class LimpHome(enum.Enum):
    """What the throwout actuator does when its command (TCU_ClutchCmd) times out."""

    OPEN = "open"  # a real actuator's limp home: it opens the clutch (at limp_home_rate_mm_s)
    HOLD = "hold"  # it holds the last command (a clutch left where the TCU died)


_ACTUATOR_RANGES = {
    "time_constant_s": (0.0, 1.0),  # 0 = no lag
    "rate_limit_mm_s": (1.0, 10_000.0),
    "limp_home_rate_mm_s": (1.0, 10_000.0),
    "position_min_mm": (-10.0, 50.0),
    "position_max_mm": (0.0, 50.0),
    "initial_position_mm": (-10.0, 50.0),
}


@with_ranges(_ACTUATOR_RANGES)
@dataclass(frozen=True)
class ActuatorParams:
    """Throw-out bearing actuator: first-order lag with rate and position limits.

    Per 1 ms step: x += clip((x_cmd - x)(1 - exp(-h/tau)), -rate h, +rate h), then
    x is clipped to [``position_min_mm``, ``position_max_mm``] (the commanded position is
    clipped to the same stroke first).

    Limp home: when the command times out, ``limp_home`` OPEN ramps the actuator's own
    set-point from the last command down to ``position_min_mm`` at ``limp_home_rate_mm_s``
    (and the lag and rate limit still apply); HOLD keeps the last command.
    """

    time_constant_s: float = 0.020
    rate_limit_mm_s: float = 200.0
    position_min_mm: float = 0.0
    position_max_mm: float = 10.0
    initial_position_mm: float = 0.0
    limp_home: LimpHome = LimpHome.OPEN
    limp_home_rate_mm_s: float = 50.0

    def limp_home_step_mm(self, frame_s: float) -> float | None:
        """How far the limp-home set-point falls per frame of `frame_s` seconds (None: HOLD)."""
        if self.limp_home is LimpHome.HOLD:
            return None
        return self.limp_home_rate_mm_s * frame_s

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        require(
            self.time_constant_s >= 0.0,
            "ActuatorParams.time_constant_s",
            self.time_constant_s,
            "be >= 0 (0 = no lag)",
        )
        require(
            self.rate_limit_mm_s > 0.0,
            "ActuatorParams.rate_limit_mm_s",
            self.rate_limit_mm_s,
            "be > 0",
        )
        require(
            self.position_max_mm > self.position_min_mm,
            "ActuatorParams.position_max_mm",
            self.position_max_mm,
            f"be > position_min_mm={self.position_min_mm}",
        )
        require(
            self.position_min_mm <= self.initial_position_mm <= self.position_max_mm,
            "ActuatorParams.initial_position_mm",
            self.initial_position_mm,
            "lie within the stroke",
        )


_ENGINE_RANGES = {
    "inertia_kg_m2": (0.02, 10.0),  # engine and flywheel: a small car (0.1) to a truck (5)
    "damping_nm_s_rad": (0.0, 5.0),
    "stall_speed_rad_s": (0.0, 200.0),  # 0 to 1900 rpm
    "initial_speed_rad_s": (0.0, 1000.0),  # 0 to 9500 rpm
}


@with_ranges(_ENGINE_RANGES)
@dataclass(frozen=True)
class EngineParams:
    """Engine crank side of eq. (4): J_ef dw_e/dt = T_e - b_e w_e - T_fc.

    The engine torque T_e is an input (the ECU's actual torque). A stall is the crank speed
    falling below ``stall_speed_rad_s`` (the no-kill speed of (13)); it is recorded, and the
    simulation goes on with the given torque (the plant does not switch the engine off).
    """

    inertia_kg_m2: float = 0.20  # J_ef = J_e + J_f (6)
    damping_nm_s_rad: float = 0.03  # b_e
    stall_speed_rad_s: float = 60.0
    initial_speed_rad_s: float = 83.8  # idle

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        require(
            self.inertia_kg_m2 > 0.0, "EngineParams.inertia_kg_m2", self.inertia_kg_m2, "be > 0"
        )
        require(
            self.damping_nm_s_rad >= 0.0,
            "EngineParams.damping_nm_s_rad",
            self.damping_nm_s_rad,
            "be >= 0",
        )
        require(
            self.stall_speed_rad_s >= 0.0,
            "EngineParams.stall_speed_rad_s",
            self.stall_speed_rad_s,
            "be >= 0",
        )
        require(
            self.initial_speed_rad_s >= 0.0,
            "EngineParams.initial_speed_rad_s",
            self.initial_speed_rad_s,
            "be >= 0",
        )


_ROAD_RANGES = {
    "grade_pct": (-50.0, 50.0),
    "rolling_coefficient": (0.0, 0.5),  # 0.01 on asphalt, 0.3 in loose sand
    "air_density_kg_m3": (0.0, 2.0),  # 0 = no air drag
    "gravity_m_s2": (9.7, 9.9),  # on the Earth's surface
}


@with_ranges(_ROAD_RANGES)
@dataclass(frozen=True)
class RoadParams:
    """Road and air, eq. (8). The grade is given in percent (rise / run * 100)."""

    grade_pct: float = 0.0
    rolling_coefficient: float = 0.012  # f
    air_density_kg_m3: float = 1.2  # rho_aria
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        require(
            -50.0 <= self.grade_pct <= 50.0,
            "RoadParams.grade_pct",
            self.grade_pct,
            "be in [-50, 50] %",
        )
        require(
            self.rolling_coefficient >= 0.0,
            "RoadParams.rolling_coefficient",
            self.rolling_coefficient,
            "be >= 0",
        )
        require(
            self.air_density_kg_m3 >= 0.0,
            "RoadParams.air_density_kg_m3",
            self.air_density_kg_m3,
            "be >= 0",
        )
        require(self.gravity_m_s2 > 0.0, "RoadParams.gravity_m_s2", self.gravity_m_s2, "be > 0")

    @property
    def slope_rad(self) -> float:
        """Road slope phi of (8) [rad] (positive uphill)."""
        return math.atan(self.grade_pct / 100.0)


_NOISE_RANGES = {
    "crank_speed_std_rad_s": (0.0, 10.0),
    "clutch_speed_std_rad_s": (0.0, 10.0),
    "wheel_speed_std_rad_s": (0.0, 2.0),
    "throwout_pos_std_mm": (0.0, 1.0),
    "load_torque_std_nm": (0.0, 1000.0),
    "load_torque_offset_nm": (-5000.0, 5000.0),
    "road_slope_std_rad": (0.0, 0.1),  # 0.1 rad: a 10 % grade
    "crank_speed_range_rad_s": (-1000.0, 2000.0),
    "clutch_speed_range_rad_s": (-1000.0, 2000.0),
    "wheel_speed_range_rad_s": (-500.0, 500.0),
    "throwout_pos_range_mm": (-10.0, 60.0),
}


@with_ranges(_NOISE_RANGES)
@dataclass(frozen=True)
class NoiseParams:
    """Sensors: Gaussian noise standard deviations and the ranges the readings saturate to.

    A standard std of 0 gives the true value. The noise is drawn from the plant's own seeded
    ``numpy.random.Generator``, always the same number of draws per sample, so a run is
    reproducible and changing one std does not change the noise of the other sensors.
    The vehicle speed reading is R_w times the wheel speed reading. The load-torque reading
    (PLANT_Vehicle.LoadTorque) also has a constant offset, ``load_torque_offset_nm`` (a sensor's
    bias or an unmodelled road load; 0 by default).
    """

    crank_speed_std_rad_s: float = 0.2
    clutch_speed_std_rad_s: float = 0.3
    wheel_speed_std_rad_s: float = 0.03
    throwout_pos_std_mm: float = 0.03
    load_torque_std_nm: float = 0.0
    load_torque_offset_nm: float = 0.0
    road_slope_std_rad: float = 0.0
    crank_speed_range_rad_s: tuple[float, float] = (0.0, 800.0)
    clutch_speed_range_rad_s: tuple[float, float] = (-50.0, 600.0)
    wheel_speed_range_rad_s: tuple[float, float] = (-10.0, 55.0)
    throwout_pos_range_mm: tuple[float, float] = (-0.5, 10.5)

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_range_rad_s") or f.name.endswith("_range_mm"):
                require(
                    len(v) == 2 and v[0] < v[1],
                    f"NoiseParams.{f.name}",
                    v,
                    "be (low, high) with low < high",
                )
            elif f.name != "load_torque_offset_nm":
                require(v >= 0.0, f"NoiseParams.{f.name}", v, "be >= 0")

    def stds(self) -> tuple[float, ...]:
        """The standard deviations in draw order."""
        return (
            self.crank_speed_std_rad_s,
            self.clutch_speed_std_rad_s,
            self.wheel_speed_std_rad_s,
            self.throwout_pos_std_mm,
            self.load_torque_std_nm,
            self.road_slope_std_rad,
        )


_DRIVER_RANGES = {
    "launch_time_s": (0.0, 1e6),  # beyond the run's duration: no launch
    "accel_pedal_pct": (0.0, 100.0),
    "accel_ramp_s": (0.0, 10.0),
    "brake_hold_pct": (0.0, 100.0),
    "brake_release_s": (0.0, 10.0),
    "n_launches": (1, 1000),
    "drive_s": (0.1, 600.0),
    "stop_brake_pct": (0.0, 100.0),
    "brake_apply_s": (0.0, 10.0),
    "standstill_s": (0.0, 600.0),
}


@with_ranges(_DRIVER_RANGES)
@dataclass(frozen=True)
class DriverParams:
    """Driver model: pedal profiles for one or repeated launches.

    Before ``launch_time_s`` the driver holds the brake at ``brake_hold_pct`` with the
    accelerator released. A launch starts the accelerator ramp to ``accel_pedal_pct`` (over
    ``accel_ramp_s``; 0 = a step) and the brake release (linear over ``brake_release_s``) and
    raises the launch request. With ``n_launches`` > 1 the driver drives for ``drive_s`` after
    each launch start, then lifts the accelerator, drops the launch request and brakes at
    ``stop_brake_pct`` (ramped over ``brake_apply_s``) until the wheels stand still, waits
    ``standstill_s`` with the brake held, and launches again from that brake. The last launch
    is driven to the end of the run.
    """

    launch_time_s: float = 0.5
    accel_pedal_pct: float = 35.0
    accel_ramp_s: float = 0.2
    brake_hold_pct: float = 0.0
    brake_release_s: float = 0.2
    n_launches: int = 1
    drive_s: float = 4.0
    stop_brake_pct: float = 30.0
    brake_apply_s: float = 0.3
    standstill_s: float = 1.0

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        for name in ("accel_pedal_pct", "brake_hold_pct", "stop_brake_pct"):
            v = getattr(self, name)
            require(0.0 <= v <= 100.0, f"DriverParams.{name}", v, "be in [0, 100] %")
        for name in (
            "launch_time_s",
            "accel_ramp_s",
            "brake_release_s",
            "brake_apply_s",
            "standstill_s",
        ):
            v = getattr(self, name)
            require(v >= 0.0, f"DriverParams.{name}", v, "be >= 0")
        require(self.n_launches >= 1, "DriverParams.n_launches", self.n_launches, "be >= 1")
        require(self.drive_s > 0.0, "DriverParams.drive_s", self.drive_s, "be > 0")


@dataclass(frozen=True)
class PlantParams:
    """All plant parameters, plus the integration step and the frame (bus cycle) period."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    clutch: ClutchParams = field(default_factory=ClutchParams)
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    engine: EngineParams = field(default_factory=EngineParams)
    road: RoadParams = field(default_factory=RoadParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    driver: DriverParams = field(default_factory=DriverParams)
    step_s: float = 0.001
    frame_s: float = STEP_S

    def __post_init__(self) -> None:
        require(
            self.step_s > 0.0 and math.isfinite(self.step_s),
            "PlantParams.step_s",
            self.step_s,
            "be > 0",
        )
        require(
            self.frame_s >= self.step_s and math.isfinite(self.frame_s),
            "PlantParams.frame_s",
            self.frame_s,
            f"be >= step_s={self.step_s}",
        )
        ratio = self.frame_s / self.step_s
        require(
            abs(ratio - round(ratio)) < 1e-9,
            "PlantParams.frame_s",
            self.frame_s,
            f"be an integer multiple of step_s={self.step_s}",
        )
        self._check_stroke()

    def _check_stroke(self) -> None:
        """The clutch works within the actuator's stroke: the bearing can open it fully
        (position_min_mm <= open_threshold_mm) and close it fully (close_point_mm <=
        position_max_mm), so every kiss-point, which lies between the two, is within the stroke."""
        clutch, actuator = self.clutch, self.actuator
        require(
            actuator.position_min_mm <= clutch.open_threshold_mm,
            "clutch.open_threshold_mm",
            clutch.open_threshold_mm,
            f"be at least actuator.position_min_mm={actuator.position_min_mm!r} "
            "(the bearing must be able to open the clutch)",
        )
        require(
            clutch.close_point_mm <= actuator.position_max_mm,
            "clutch.close_point_mm",
            clutch.close_point_mm,
            f"be at most actuator.position_max_mm={actuator.position_max_mm!r} "
            "(the kiss-point and the close point lie within the actuator's stroke)",
        )

    @property
    def steps_per_frame(self) -> int:
        return round(self.frame_s / self.step_s)
