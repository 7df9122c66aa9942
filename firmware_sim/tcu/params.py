"""TCU parameters: one frozen dataclass (`TcuParams`) for the whole joint structure.

Fields with units in their names, so a scenario's ``[tcu]`` table can override any of them; the
parameter sets of the parts that have their own dataclass are nested, with that dataclass's
defaults (the one source of each default): the clutch map (1)-(3) `clutch_map`
(``[tcu.clutch_map]``), the trust-region kiss-point identification (17)-(20) `ident`
(``[tcu.ident]``) and the MPC (9)-(15) `mpc` (``[tcu.mpc]``). `TcuParams` builds the rest:
the Kalman clutch-torque estimator (16b) (`estimator_params`), the control model (4)-(5)/(9)
(`driveline_params`) and the MPC weights of each phase (`weights`).

The TCU only knows *nominal* values. The plant has its own (true) parameters; they coincide by
default, but nothing here is ever read from the plant.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from firmware_sim._checks import (
    require,
    require_below,
    require_count,
    require_field_types,
    require_non_negative,
    require_positive,
    require_ranges,
    with_ranges,
)
from firmware_sim.tcu.clutch_dynamics import ActuatorModelParams
from firmware_sim.tcu.clutch_fit import ClutchFitParams
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.driveline_model import (
    NOMINAL_VEHICLE_MASS_KG,
    NOMINAL_WHEEL_RADIUS_M,
    DrivelineParams,
)
from firmware_sim.tcu.estimator import EstimatorParams, TorqueModel
from firmware_sim.tcu.kisspoint import IdentParams
from firmware_sim.tcu.learning import LearnParams
from firmware_sim.tcu.mass import MassParams, VehicleMassEstimator
from firmware_sim.tcu.mpc_params import MpcParams, MpcPhase, MpcWeights
from firmware_sim.tcu.wheel_observer import WheelObserverParams
from firmware_sim.timebase import STEP_S

__all__ = ["TcuParams"]


_POSITIVE = (
    "dt_s",
    "wheel_radius_m",
    "vehicle_mass_kg",
    "launch_speed_min_rad_s",
    "engagement_time_min_s",
    "engagement_time_per_slope_s_rad",
    "engine_rise_time_s",
    "clutch_jerk_time_s",
    "slip_close_time_s",
    "close_rate_mm_s",
    "handback_rate_nm_s",
    "kisspoint_slew_mm_s",
    "kisspoint_slew_standstill_mm_s",
    "friction_slew_per_s",
    "friction_slew_standstill_per_s",
    "idle_speed_rad_s",
)
_NON_NEGATIVE = (
    "rolling_coefficient",
    "ecu_torque_lag_s",
    "torque_request_resolution_nm",
    "standby_gap_mm",
    "plan_freeze_s",
    "launch_pedal_min_pct",
    "launch_min_slip_rad_s",
    "clutch_gate_slip_rad_s",
    "plan_jerk_m_s3",
    "plan_jerk_full_pedal_m_s3",
    "clutch_jerk_margin",
    "launch_brake_release_pct",
    "brake_abort_pct",
    "lockup_push_rad_s2",
    "lockup_push_max_rad_s",
    "lock_slip_mean_tol_rad_s",
    "lockup_entry_slip_rad_s",
    "lockup_lead_s",
    "lock_slip_tol_rad_s",
    "lockup_timeout_s",
    "closed_margin_mm",
    "handback_tol_nm",
    "engaged_open_brake_pct",
    "engaged_open_speed_rad_s",
    "stall_risk_speed_rad_s",
    "open_done_mm",
    "wheel_standstill_rad_s",
)
_COUNTS = (
    "lock_detect_steps",
    "fault_recover_steps",
    "qp_fault_steps",
    "input_debounce_steps",
)
_NESTED = {
    "clutch_map": ClutchMapParams,
    "actuator": ActuatorModelParams,
    "wheel_observer": WheelObserverParams,
    "mass": MassParams,
    "ident": IdentParams,
    "learn": LearnParams,
    "mpc": MpcParams,
}


_PCT = (0.0, 100.0)
_TCU_RANGES = {
    "dt_s": (0.001, 0.1),
    # nominal driveline and road load: a small car to a loaded 40 t truck
    "j_ef_kg_m2": (0.02, 10.0),
    "b_e_nm_s_rad": (0.0, 5.0),
    "b_g_nm_s_rad": (0.0, 10.0),
    "r1": (0.3, 20.0),
    "rd": (1.0, 10.0),
    "vehicle_mass_kg": (300.0, 40_000.0),
    "wheel_radius_m": (0.15, 0.8),
    "rolling_coefficient": (0.0, 0.5),
    # estimator noise
    "est_speed_noise_std_rad_s": (0.0, 10.0),
    "est_torque_rw_std_nm": (0.0, 1000.0),
    "est_torque_rate_rw_std_nm_s": (0.0, 10_000.0),
    "est_speed_process_std_rad_s": (0.0, 10.0),
    "est_initial_torque_std_nm": (0.0, 5000.0),
    "est_initial_rate_std_nm_s": (0.0, 50_000.0),
    "est_increment_error_fraction": (0.0, 10.0),
    # identification
    "kisspoint_initial_mm": (0.0, 50.0),
    "kisspoint_slew_mm_s": (0.01, 1000.0),
    "kisspoint_slew_standstill_mm_s": (0.01, 1000.0),
    "friction_slew_per_s": (1e-3, 100.0),
    "friction_slew_standstill_per_s": (1e-3, 100.0),
    # MPC weights (15)
    **{
        f"w_{phase}_{name}": (0.0, 1e4)
        for phase in ("launch", "lockup")
        for name in (
            "engine_speed",
            "wheel_speed",
            "engine_torque",
            "clutch_torque",
            "engine_torque_rate",
            "clutch_torque_rate",
            "slip_speed",
            "slip_speed_rate",
        )
    },
    "ecu_torque_lag_s": (0.0, 1.0),
    "torque_request_resolution_nm": (0.0, 10.0),
    # supervisor
    "idle_speed_rad_s": (30.0, 200.0),
    "standby_gap_mm": (0.0, 10.0),
    "launch_speed_min_rad_s": (30.0, 800.0),
    "launch_speed_max_rad_s": (30.0, 800.0),
    "engagement_time_max_s": (0.05, 10.0),
    "engagement_time_min_s": (0.05, 10.0),
    "engagement_time_per_slope_s_rad": (0.0, 20.0),
    "engine_rise_time_s": (0.01, 10.0),
    "clutch_jerk_time_s": (0.01, 10.0),
    "accel_settle_s": (0.0, 5.0),
    "slip_close_time_s": (0.01, 10.0),
    "plan_freeze_s": (0.0, 10.0),
    "launch_pedal_min_pct": _PCT,
    "launch_min_slip_rad_s": (0.0, 500.0),
    "clutch_gate_slip_rad_s": (0.0, 500.0),
    "plan_jerk_m_s3": (0.1, 1000.0),
    "plan_jerk_full_pedal_m_s3": (0.1, 1000.0),
    "plan_jerk_pedal_pct": (0.0, 99.0),
    "launch_accel_max_m_s2": (0.1, 100.0),
    "clutch_jerk_margin": (1.0, 100.0),
    "launch_brake_release_pct": _PCT,
    "brake_abort_pct": _PCT,
    "lockup_entry_slip_rad_s": (0.0, 500.0),
    "lockup_lead_s": (0.0, 10.0),
    "lockup_push_rad_s2": (0.0, 1000.0),
    "lockup_push_max_rad_s": (0.0, 100.0),
    "lockup_landing_s": (0.0, 5.0),
    "lockup_push_after_rad_s2": (0.0, 1000.0),
    "lock_slip_tol_rad_s": (0.0, 100.0),
    "lock_slip_mean_tol_rad_s": (0.0, 100.0),
    "lock_detect_steps": (1, 1000),
    "lockup_timeout_s": (0.0, 60.0),
    "closed_margin_mm": (0.0, 10.0),
    "close_rate_mm_s": (0.01, 1000.0),
    "handback_rate_nm_s": (0.1, 100_000.0),
    "handback_tol_nm": (0.0, 1000.0),
    "engaged_open_brake_pct": _PCT,
    "engaged_open_speed_rad_s": (0.0, 500.0),
    "stall_risk_speed_rad_s": (0.0, 500.0),
    "open_done_mm": (0.0, 50.0),
    "wheel_standstill_rad_s": (0.0, 10.0),
    "fault_recover_steps": (1, 10_000),
    "qp_fault_steps": (1, 10_000),
    "input_debounce_steps": (1, 100),
    "tracking_tolerance_mm": (0.05, 10.0),
    "tracking_time_s": (0.01, 10.0),
}


@with_ranges(_TCU_RANGES)
@dataclass(frozen=True)
class TcuParams:
    """All TCU parameters (nominal model, identification, MPC, supervisor).

    Nominal driveline (4)-(7) (defaults: `DrivelineParams`'): j_ef_kg_m2 (J_ef), b_e_nm_s_rad
    (b_e), b_g_nm_s_rad (b_g), r1, rd, vehicle_mass_kg (m), wheel_radius_m (R_w). J_v of (7) is not a field: `j_v_kg_m2` derives
    it from m, R_w, r1 and rd (vehicle mass included as m R_w^2, the driveline inertias of
    `DrivelineParams.from_vehicle`), so a changed mass or wheel radius changes the model too.
    Nominal road load (8): vehicle_mass_kg (the mass estimate's start), wheel_radius_m,
    rolling_coefficient (`VehicleMassEstimator.road_load_nm`).

    Clutch map (1)-(3): clutch_map, a `ClutchMapParams` (TOML table ``[tcu.clutch_map]``).

    Estimator (16b) (Kalman filter on [w_e, T_fc(, dT_fc/dt)]): est_*, the noise and model
    fields of `EstimatorParams` (their defaults are that class's); the engine model (J_ef, b_e)
    and the sample time are the nominal driveline's and dt_s. The clutch torque's known change
    per frame (the FRAME_MEAN model's input) comes from the clutch commands through the nominal
    actuator, actuator, an `ActuatorModelParams` (``[tcu.actuator]``, see
    `firmware_sim.tcu.clutch_dynamics`).

    Identification (17)-(20): kisspoint_initial_mm is the estimate the TCU starts from (its
    stored value); ident, an `IdentParams` (``[tcu.ident]``), whose x_cls is the clutch map's
    unless it sets its own. The kiss point and the friction scale s = mu / mu_nominal are
    learned at standstill (learn, a `LearnParams`, ``[tcu.learn]``, whose fit is bounded by
    ident's lower_mm and upper_mm: `fit_params`) and identified together in the slip phase
    (`firmware_sim.tcu.adaptation`); the map follows the friction scale at most
    friction_slew_per_s (friction_slew_standstill_per_s while the wheel stands). The clutch map inverse follows a new estimate at most
    kisspoint_slew_mm_s (a jump of the kiss-point used by the inverse would be a step of the
    clutch torque, i.e. a jerk), or kisspoint_slew_standstill_mm_s while the wheel stands (a
    held car does not feel it: a hill start corrects its kiss-point before it moves off).

    MPC (9)-(15): mpc, an `MpcParams` (``[tcu.mpc]``): horizons, limits of (10)-(14), slack
    weight rho_eps, solver settings; its dt_s must be the TCU's. Weights per phase (the diagonals of W_y, W_u, W_du of (15), entering squared):
    w_<phase>_engine_speed, w_<phase>_wheel_speed [1/(rad/s)], w_<phase>_engine_torque,
    w_<phase>_clutch_torque [1/Nm] (input weights), w_<phase>_engine_torque_rate,
    w_<phase>_clutch_torque_rate [1/Nm] (input-rate weights), w_<phase>_slip_speed,
    w_<phase>_slip_speed_rate [1/(rad/s)] (slip-speed error and its change per step, the
    lock-up terms of `firmware_sim.tcu.mpc`); <phase> is `launch` (slip) or `lockup`. The input
    weights pull the moves towards the plan's feed-forward torques
    (`firmware_sim.tcu.feedforward`), so the launch is as smooth as its plan.
    Clutch-torque rate, outside the QP (`VehicleMassEstimator.torque_step_nm`): in LAUNCH and
    LOCKUP the set-point changes either way, in ENGAGED the capacity rises, at most at the rate
    that makes clutch_jerk_margin times the plan's design jerk (`references.plan_jerk_m_s3`)
    in the lightest car the mass estimate allows (R_w r1 rd / J_v per Nm/s while slipping): a
    new vehicle model, the lock-up's weights, the closing clutch do not step the torque.

    Vehicle side: the MPC starts from the wheel speed of `WheelSpeedObserver` (Kalman filter
    on (5) with the clutch-torque estimate, the TCU's road load, the wheel- and the clutch-speed
    sensors), wheel_observer, a `WheelObserverParams` (``[tcu.wheel_observer]``); the mass from
    the drive, mass, a `MassParams` (``[tcu.mass]``): the MPC's model follows it.

    ECU, nominal (the TCU compensates the delay of its torque request through the ECU):
    ecu_torque_lag_s is the ECU's torque build-up lag (0: none, the request is the set-point);
    the build-up rate limit is mpc.engine_torque_rate_max_nm_per_step, which the request itself
    keeps too, less torque_request_resolution_nm (the resolution it is sent with, the DBC's
    TorqueRequest factor), so that the rounded requests on the bus keep it.

    Supervisor (see `firmware_sim.tcu.supervisor`):
    - idle_speed_rad_s: the ECU's idle speed (the launch starts from it);
    - standby_gap_mm: in IDLE the clutch waits this far below the kiss-point estimate;
    - launch_speed_min_rad_s / launch_speed_max_rad_s: engine launch speed at 0 / 100 % pedal;
    - engagement_time_max_s / engagement_time_min_s: planned engagement time (launch start
      to lock-up) at 0 / 100 % pedal; engagement_time_per_slope_s_rad: longer uphill by this
      per rad of the road's slope (8 %: +0.10 s);
    - engine_rise_time_s: time for the engine-speed reference to rise to the launch speed;
    - clutch_jerk_time_s: the clutch-speed reference's acceleration ramps up over at least this
      time, longer where the plan's design jerk plan_jerk_m_s3 (up to plan_jerk_pedal_pct, rising to
      plan_jerk_full_pedal_m_s3 at 100 %) asks for it, and the vehicle's acceleration at the
      lock-up at most launch_accel_max_m_s2 (`firmware_sim.tcu.references`);
    - accel_settle_s: that ramp ends at least this long before the planned lock-up, so the
      clutch torque has stopped rising and the actuator's lag has settled when the slip lands
      (a ramp that ends at the landing leaves the bearing catching up as the slip closes);
    - slip_close_time_s: the slip reference closes (to zero, with zero slope) over the last
      slip_close_time_s of the engagement;
    - plan_freeze_s: the plan follows the pedal (its largest value so far) for this long;
    - launch_pedal_min_pct: a launch request needs at least this much pedal; after the pedal
      has passed it, dropping below it again aborts the launch;
    - launch_min_slip_rad_s: the launch speed is at least the clutch speed at the start plus
      this (a rolling start, e.g. after a fault, still closes a positive slip);
    - clutch_gate_slip_rad_s: in LAUNCH the clutch stays at standby until the measured slip
      has exceeded this once: the model (4)-(5) has T_fc >= 0 driving the wheels, which is
      wrong while the engine is slower than the clutch (a rolling start from idle);
    - launch_brake_release_pct: the clutch-speed reference starts once the brake pedal is
      below this (hill start: the clutch only holds the car against the grade until then);
    - brake_abort_pct: the driver pressing the brake beyond this (having released it) aborts;
    - lockup_entry_slip_rad_s / lockup_lead_s: LAUNCH -> LOCKUP when the slip speed falls below
      the first (having been above it in this launch: a rolling start begins with a negative
      slip), or lockup_lead_s before the planned engagement time;
    - lockup_push_rad_s2 / lockup_push_max_rad_s / lockup_landing_s: the slip reference lands,
      lockup_landing_s before T, on the line k_push (T - t), through zero at T and down to
      -push_max after it (at lockup_push_after_rad_s2): the slip closes at k_push over the
      last frames before the lock-up;
    - lock_slip_tol_rad_s / lock_slip_mean_tol_rad_s / lock_detect_steps: locked when the last
      lock_detect_steps measured slips are all below the first and their mean below the second;
    - lockup_timeout_s: LOCKUP longer than this closes the clutch anyway;
    - closed_margin_mm / close_rate_mm_s: in ENGAGED the clutch is ramped to x_cls + margin,
      its capacity rising at most at the clutch-torque rate above (`firmware_sim.tcu.closing`);
    - handback_rate_nm_s / handback_tol_nm: in ENGAGED the torque request is ramped towards
      the driver's demand and released (NONE) once within the tolerance;
    - engaged_open_brake_pct: in ENGAGED, the brake beyond this without a launch request
      (braking to a stop) opens the clutch; engaged_open_speed_rad_s: so does the engine speed
      falling below it (the vehicle slowing down in gear);
    - stall_risk_speed_rad_s: an engine speed below it during an engagement opens the clutch
      (fault_stall_risk);
    - open_done_mm: OPENING is over when the measured bearing position is below it;
    - wheel_standstill_rad_s: a wheel speed reading within +- this is standstill;
    - fault_recover_steps: valid inputs needed for that many steps to leave FAULT;
    - qp_fault_steps: that many consecutive MPC fallbacks are a QP_FAILURE fault;
    - input_debounce_steps: an input flagged invalid (timed out) is a fault only once its
      debounce count reaches this (+1 per invalid step, -1 per valid one, as opendbc counts bad
      counters); until then its last valid values stand in (`tcu.input_check.InputDebounce`).
      With the receiver's 3-cycle timeout, 4 makes a fault of 7 consecutive lost frames;
    - tracking_tolerance_mm / tracking_time_s: the measured bearing position further than the
      tolerance from that expectation for longer than the time is an ACTUATOR_TRACKING fault
      (`tcu.tracking.TrackingMonitor`), which expects the bearing to follow the nominal
      actuator of `actuator` (first-order lag with a rate limit, [tcu.actuator]);

    The firmware keeps no wall-clock figures: the node that runs it measures the step time.
    """

    dt_s: float = STEP_S

    # -- nominal driveline (4)-(7) and road load (8) -------------------------------------------
    j_ef_kg_m2: float = DrivelineParams.j_ef_kg_m2
    b_e_nm_s_rad: float = DrivelineParams.b_e_nm_s_rad
    b_g_nm_s_rad: float = DrivelineParams.b_g_nm_s_rad
    r1: float = DrivelineParams.r1
    rd: float = DrivelineParams.rd
    vehicle_mass_kg: float = NOMINAL_VEHICLE_MASS_KG
    wheel_radius_m: float = NOMINAL_WHEEL_RADIUS_M
    rolling_coefficient: float = 0.012

    # -- clutch map (1)-(3) ---------------------------------------------------------------------
    clutch_map: ClutchMapParams = field(default_factory=ClutchMapParams)

    # -- estimator (16b) ------------------------------------------------------------------------
    est_model: TorqueModel = EstimatorParams.model
    est_speed_noise_std_rad_s: float = EstimatorParams.speed_noise_std_rad_s
    est_torque_rw_std_nm: float = EstimatorParams.torque_rw_std_nm
    est_torque_rate_rw_std_nm_s: float = EstimatorParams.torque_rate_rw_std_nm_s
    est_increment_error_fraction: float = EstimatorParams.increment_error_fraction
    est_speed_process_std_rad_s: float = EstimatorParams.speed_process_std_rad_s
    est_initial_torque_std_nm: float = EstimatorParams.initial_torque_std_nm
    est_initial_rate_std_nm_s: float = EstimatorParams.initial_rate_std_nm_s
    actuator: ActuatorModelParams = field(default_factory=ActuatorModelParams)
    wheel_observer: WheelObserverParams = field(default_factory=WheelObserverParams)
    mass: MassParams = field(default_factory=MassParams)

    # -- identification (17)-(20) ---------------------------------------------------------------
    kisspoint_initial_mm: float = 4.5
    kisspoint_slew_mm_s: float = 3.0
    kisspoint_slew_standstill_mm_s: float = 30.0
    friction_slew_per_s: float = 0.3
    friction_slew_standstill_per_s: float = 3.0
    clutch_jerk_margin: float = 1.5
    ident: IdentParams = field(default_factory=IdentParams)
    learn: LearnParams = field(default_factory=LearnParams)

    # -- MPC (9)-(15) ---------------------------------------------------------------------------
    mpc: MpcParams = field(default_factory=MpcParams)

    # weights, slip (launch) phase
    w_launch_engine_speed: float = 1.0
    w_launch_wheel_speed: float = 15.0
    w_launch_engine_torque: float = 0.1
    w_launch_clutch_torque: float = 0.3
    w_launch_engine_torque_rate: float = 0.1
    w_launch_clutch_torque_rate: float = 0.4
    w_launch_slip_speed: float = 0.0
    w_launch_slip_speed_rate: float = 0.0
    # weights, lock-up phase (no-lurch: slip speed and its rate to zero together)
    w_lockup_engine_speed: float = 0.2
    w_lockup_wheel_speed: float = 3.0
    w_lockup_engine_torque: float = 0.3
    w_lockup_clutch_torque: float = 0.3
    w_lockup_engine_torque_rate: float = 0.1
    w_lockup_clutch_torque_rate: float = 1.0
    w_lockup_slip_speed: float = 3.0
    w_lockup_slip_speed_rate: float = 10.0

    # -- ECU (nominal) --------------------------------------------------------------------------
    ecu_torque_lag_s: float = 0.02
    torque_request_resolution_nm: float = 0.1

    # -- supervisor -----------------------------------------------------------------------------
    idle_speed_rad_s: float = 83.8
    standby_gap_mm: float = 0.3
    launch_speed_min_rad_s: float = 100.0
    launch_speed_max_rad_s: float = 260.0
    engagement_time_max_s: float = 1.43
    engagement_time_min_s: float = 0.8
    engagement_time_per_slope_s_rad: float = 1.2
    engine_rise_time_s: float = 0.35
    clutch_jerk_time_s: float = 0.4
    accel_settle_s: float = 0.35
    plan_jerk_m_s3: float = 6.0
    plan_jerk_full_pedal_m_s3: float = 9.0
    plan_jerk_pedal_pct: float = 60.0
    launch_accel_max_m_s2: float = 6.0
    slip_close_time_s: float = 0.5
    plan_freeze_s: float = 0.25
    launch_pedal_min_pct: float = 1.0
    launch_min_slip_rad_s: float = 20.0
    clutch_gate_slip_rad_s: float = 5.0
    launch_brake_release_pct: float = 0.5
    brake_abort_pct: float = 5.0
    lockup_entry_slip_rad_s: float = 20.0
    lockup_lead_s: float = 0.2
    lockup_push_rad_s2: float = 3.0
    lockup_push_max_rad_s: float = 1.0
    lockup_landing_s: float = 0.25
    lockup_push_after_rad_s2: float = 6.0
    lock_slip_tol_rad_s: float = 2.5
    lock_slip_mean_tol_rad_s: float = 0.08
    lock_detect_steps: int = 15
    lockup_timeout_s: float = 1.0
    closed_margin_mm: float = 0.5
    close_rate_mm_s: float = 4.0
    handback_rate_nm_s: float = 100.0
    handback_tol_nm: float = 1.0
    engaged_open_brake_pct: float = 5.0
    engaged_open_speed_rad_s: float = 80.0
    stall_risk_speed_rad_s: float = 65.0
    open_done_mm: float = 0.5
    wheel_standstill_rad_s: float = 0.15
    fault_recover_steps: int = 5
    qp_fault_steps: int = 5
    input_debounce_steps: int = 4
    tracking_tolerance_mm: float = 1.0
    tracking_time_s: float = 0.15

    def __post_init__(self) -> None:
        for name, cls in _NESTED.items():
            value = getattr(self, name)
            require(isinstance(value, cls), f"TcuParams.{name}", value, f"be a {cls.__name__}")
        require_field_types(self)
        require_ranges(self)
        for name in _POSITIVE:
            require_positive(f"TcuParams.{name}", getattr(self, name))
        for name in _NON_NEGATIVE:
            require_non_negative(f"TcuParams.{name}", getattr(self, name))
        for name in _COUNTS:
            require_count(f"TcuParams.{name}", getattr(self, name), 1)
        require(
            isinstance(self.est_model, TorqueModel),
            "TcuParams.est_model",
            self.est_model,
            "be a TorqueModel",
        )
        self._check_plan_limits()
        self._check_parts()

    def _check_plan_limits(self) -> None:
        """The pedal maps and the plan's times fit together (see `LaunchPlan`)."""
        for low, high in (
            ("launch_speed_min_rad_s", "launch_speed_max_rad_s"),
            ("engagement_time_min_s", "engagement_time_max_s"),
        ):
            require(
                getattr(self, high) >= getattr(self, low),
                f"TcuParams.{high}",
                getattr(self, high),
                f"be >= {low}={getattr(self, low)!r}",
            )
        t_min = self.engagement_time_min_s
        require_below(
            "TcuParams.slip_close_time_s", self.slip_close_time_s, "engagement_time_min_s", t_min
        )
        require_below(
            "TcuParams.clutch_jerk_time_s",
            self.clutch_jerk_time_s,
            "twice engagement_time_min_s",
            2.0 * t_min,
        )

    def _check_parts(self) -> None:
        """The nested parameter sets fit together; every built one is built once, so a bad
        combination fails here, by name."""
        clutch, ident = self.clutch_map, self.ident
        require(
            self.mpc.dt_s == self.dt_s,
            "TcuParams.mpc.dt_s",
            self.mpc.dt_s,
            f"equal TcuParams.dt_s={self.dt_s!r} (the model (9) is discretised at the TCU step)",
        )
        require(
            ident.lower_mm <= self.kisspoint_initial_mm <= ident.upper_mm,
            "TcuParams.kisspoint_initial_mm",
            self.kisspoint_initial_mm,
            f"lie in [ident.lower_mm, ident.upper_mm] = [{ident.lower_mm}, {ident.upper_mm}]",
        )
        require_below(
            "TcuParams.ident.upper_mm", ident.upper_mm, "its x_cls_mm", ident.x_cls(clutch)
        )
        require_below(
            "TcuParams.closed_margin_mm",
            self.closed_margin_mm,
            "clutch_map.stroke_max_mm - x_cls_mm",
            clutch.stroke_max_mm - clutch.x_cls_mm,
            strict=False,
        )
        require_below(
            "TcuParams.torque_request_resolution_nm",
            self.torque_request_resolution_nm,
            "mpc.engine_torque_rate_max_nm_per_step",
            self.mpc.engine_torque_rate_max_nm_per_step,
        )
        self.estimator_params()
        self.driveline_params()
        self.fit_params()
        for phase in MpcPhase:
            self.weights(phase)

    # -- derived values -----------------------------------------------------------------------
    @property
    def total_ratio(self) -> float:
        """r1 rd: clutch-disc speed over wheel speed."""
        return self.r1 * self.rd

    @property
    def j_v_kg_m2(self) -> float:
        """J_v of (7) [kg m^2] from the vehicle fields (137.09 with the defaults)."""
        return self.driveline_params().j_v_kg_m2

    @property
    def closed_position_mm(self) -> float:
        """Throwout position of the fully closed clutch in ENGAGED: x_cls + closed_margin_mm."""
        return self.clutch_map.x_cls_mm + self.closed_margin_mm

    # -- built parameter sets -------------------------------------------------------------------
    def mass_estimator(self) -> VehicleMassEstimator:
        """The vehicle-mass estimator (`firmware_sim.tcu.mass`), from the nominal mass."""
        return VehicleMassEstimator(
            self.mass,
            self.driveline_params(),
            self.vehicle_mass_kg,
            self.wheel_radius_m,
            self.rolling_coefficient,
            self.dt_s,
        )

    def fit_params(self) -> ClutchFitParams:
        """The 2-D fit of kiss point and friction (`learn.fit`) within ident's kiss bounds."""
        return dataclasses.replace(
            self.learn.fit, kiss_lower_mm=self.ident.lower_mm, kiss_upper_mm=self.ident.upper_mm
        )

    def estimator_params(self) -> EstimatorParams:
        """The Kalman clutch-torque estimator (16b) on the nominal engine side (4)."""
        return EstimatorParams(
            inertia_kg_m2=self.j_ef_kg_m2,
            damping_nm_s_rad=self.b_e_nm_s_rad,
            dt_s=self.dt_s,
            speed_noise_std_rad_s=self.est_speed_noise_std_rad_s,
            torque_rw_std_nm=self.est_torque_rw_std_nm,
            torque_rate_rw_std_nm_s=self.est_torque_rate_rw_std_nm_s,
            increment_error_fraction=self.est_increment_error_fraction,
            speed_process_std_rad_s=self.est_speed_process_std_rad_s,
            model=self.est_model,
            initial_torque_std_nm=self.est_initial_torque_std_nm,
            initial_rate_std_nm_s=self.est_initial_rate_std_nm_s,
        )

    def driveline_params(self, mass_kg: float | None = None) -> DrivelineParams:
        """The slip-phase driveline (4)-(5) of the MPC's model (9), J_v by (7) at the nominal
        vehicle mass or at mass_kg (the estimate's, `firmware_sim.tcu.mass`)."""
        return DrivelineParams.from_vehicle(
            vehicle_mass_kg=self.vehicle_mass_kg if mass_kg is None else mass_kg,
            wheel_radius_m=self.wheel_radius_m,
            j_ef_kg_m2=self.j_ef_kg_m2,
            b_e_nm_s_rad=self.b_e_nm_s_rad,
            b_g_nm_s_rad=self.b_g_nm_s_rad,
            r1=self.r1,
            rd=self.rd,
        )

    def weights(self, phase: MpcPhase) -> MpcWeights:
        """The weights of (15) for a phase (SLIP = LAUNCH state, LOCKUP = LOCKUP state)."""
        p = "launch" if MpcPhase(phase) is MpcPhase.SLIP else "lockup"

        def w(name: str) -> float:
            return getattr(self, f"w_{p}_{name}")

        return MpcWeights(
            output=(w("engine_speed"), w("wheel_speed")),
            input=(w("engine_torque"), w("clutch_torque")),
            input_rate=(w("engine_torque_rate"), w("clutch_torque_rate")),
            slip_speed=w("slip_speed"),
            slip_speed_rate=w("slip_speed_rate"),
        )
