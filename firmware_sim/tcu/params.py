"""TCU parameters: one flat, frozen dataclass (`TcuParams`) for the whole joint structure.

Flat fields with units in their names, so a scenario's ``[tcu]`` table can override any of them.
`TcuParams` builds the sub-parameters of the parts it feeds: the clutch map (1)-(3)
(`clutch_map_params`), the Kalman clutch-torque estimator (16b) (`estimator_params`), the
trust-region kiss-point identification (17)-(20) (`ident_params`), the control model (4)-(5)/(9)
(`driveline_params`) and the MPC (10)-(15) (`mpc_params`, `weights`).

The TCU only knows *nominal* values. The plant has its own (true) parameters; they coincide by
default, but nothing here is ever read from the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from firmware_sim._checks import (
    require_count,
    require_finite,
    require_non_negative,
    require_positive,
)
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.driveline_model import DrivelineParams
from firmware_sim.tcu.estimator import EstimatorParams, TorqueModel
from firmware_sim.tcu.kisspoint import IdentParams
from firmware_sim.tcu.mpc import MpcParams, MpcPhase, MpcWeights

__all__ = ["TcuParams"]

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class TcuParams:
    """All TCU parameters (nominal model, identification, MPC, supervisor).

    Nominal driveline (4)-(7): j_ef_kg_m2 (J_ef), b_e_nm_s_rad (b_e), b_g_nm_s_rad (b_g), r1,
    rd, vehicle_mass_kg (m), wheel_radius_m (R_w). J_v of (7) is not a field: `j_v_kg_m2` derives
    it from m, R_w, r1 and rd (vehicle mass included as m R_w^2, the driveline inertias of
    `DrivelineParams.from_vehicle`), so a changed mass or wheel radius changes the model too.
    Nominal road load (8) at standstill: vehicle_mass_kg, wheel_radius_m, rolling_coefficient
    (see `standstill_load_nm`).

    Clutch map (1)-(3): clutch_* (n, R, mu, beta, F, x_cls, stroke, lower limit of sat()).

    Estimator (16b) (Kalman filter on [w_e, T_fc(, dT_fc/dt)]): est_*.

    Identification (17)-(20): kisspoint_initial_mm is the estimate the TCU starts from (its
    stored value); ident_* are the fields of `IdentParams`. The clutch map inverse follows a
    new estimate at most kisspoint_slew_mm_s (a jump of the kiss-point used by the inverse
    would be a step of the clutch torque, i.e. a jerk).

    MPC (9)-(15): mpc_* horizons and solver accuracy, limits of (10)-(14), slack weight rho_eps.
    Weights per phase (the diagonals of W_y, W_u, W_du of (15), entering squared):
    w_<phase>_engine_speed, w_<phase>_wheel_speed [1/(rad/s)], w_<phase>_engine_torque,
    w_<phase>_clutch_torque [1/Nm] (input weights), w_<phase>_engine_torque_rate,
    w_<phase>_clutch_torque_rate [1/Nm] (input-rate weights), w_<phase>_slip_speed,
    w_<phase>_slip_speed_rate [1/(rad/s)] (slip-speed error and its change per step, the
    lock-up terms of `firmware_sim.tcu.mpc`); <phase> is `launch` (slip) or `lockup`.

    ECU, nominal (the TCU compensates the delay of its torque request through the ECU):
    ecu_torque_lag_s is the ECU's torque build-up lag (0: none, the request is the set-point);
    the build-up rate limit is mpc_engine_torque_rate_max_nm_per_step.

    Supervisor (see `firmware_sim.tcu.supervisor`):
    - idle_speed_rad_s: the ECU's idle speed (the launch starts from it);
    - standby_gap_mm: in IDLE the clutch waits this far below the kiss-point estimate;
    - launch_speed_min_rad_s / launch_speed_max_rad_s: engine launch speed at 0 / 100 % pedal;
    - engagement_time_max_s / engagement_time_min_s: planned engagement time (launch start
      to lock-up) at 0 / 100 % pedal;
    - engine_rise_time_s: time for the engine-speed reference to rise to the launch speed;
    - clutch_jerk_time_s: the clutch-speed reference's acceleration ramps up over this time;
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
    - lockup_push_rad_s2 / lockup_push_max_rad_s: after the planned lock-up instant the slip
      reference goes negative at this rate, down to minus this value, so that a slip left just
      above zero crosses it (and the clutch locks) at a small rate;
    - lock_slip_tol_rad_s / lock_slip_mean_tol_rad_s / lock_detect_steps: locked when the last
      lock_detect_steps measured slips are all below the first and their mean below the second;
    - lockup_timeout_s: LOCKUP longer than this closes the clutch anyway;
    - closed_margin_mm / close_rate_mm_s: in ENGAGED the clutch is ramped to x_cls + margin;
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
    - timing_window: step times kept for the p50/p99 figures.
    """

    dt_s: float = 0.01

    # -- nominal driveline (4)-(7) and road load (8) -------------------------------------------
    j_ef_kg_m2: float = 0.20
    b_e_nm_s_rad: float = 0.03
    b_g_nm_s_rad: float = 0.01
    r1: float = 3.8
    rd: float = 3.9
    vehicle_mass_kg: float = 1450.0
    wheel_radius_m: float = 0.30
    rolling_coefficient: float = 0.012

    # -- clutch map (1)-(3) ---------------------------------------------------------------------
    clutch_n_pairs: int = 2
    clutch_radius_m: float = 0.11
    clutch_mu: float = 0.40
    clutch_beta_s_per_rad: float = 2e-4
    clutch_force_max_n: float = 4830.0
    clutch_x_cls_mm: float = 7.0
    clutch_stroke_max_mm: float = 10.0
    clutch_mu_sat_min: float = 0.20

    # -- estimator (16b) ------------------------------------------------------------------------
    est_model: TorqueModel = TorqueModel.RANDOM_RAMP
    est_speed_noise_std_rad_s: float = 0.5
    est_torque_rw_std_nm: float = 1.0
    est_torque_rate_rw_std_nm_s: float = 20.0
    est_speed_process_std_rad_s: float = 0.005
    est_initial_torque_std_nm: float = 50.0
    est_initial_rate_std_nm_s: float = 200.0

    # -- identification (17)-(20) ---------------------------------------------------------------
    kisspoint_initial_mm: float = 4.5
    kisspoint_slew_mm_s: float = 3.0
    ident_lower_mm: float = 3.0
    ident_upper_mm: float = 6.0
    ident_window_samples: int = 150
    ident_slot_samples: int = 25
    ident_max_iterations: int = 8
    ident_initial_radius_mm: float = 1.0
    ident_step_tol_mm: float = 1e-3
    ident_min_slip_rad_s: float = 2.0
    ident_xcls_margin_mm: float = 0.25
    ident_min_samples: int = 20
    ident_engaged_torque_nm: float = 15.0
    ident_min_engaged_samples: int = 10
    ident_min_position_span_mm: float = 0.3
    ident_max_estimate_std_mm: float = 0.05

    # -- MPC (9)-(15) ---------------------------------------------------------------------------
    mpc_prediction_horizon: int = 10
    mpc_control_horizon: int = 3
    mpc_engine_torque_min_nm: float = -73.0
    mpc_engine_torque_max_nm: float = 320.0
    mpc_clutch_torque_min_nm: float = 0.0
    mpc_clutch_torque_max_nm: float = 425.0
    mpc_engine_torque_rate_max_nm_per_step: float = 20.0
    mpc_engine_speed_min_rad_s: float = 60.0
    mpc_engine_speed_max_rad_s: float = 600.0
    mpc_clutch_speed_min_rad_s: float = 0.0
    mpc_slack_weight: float = 1e5
    mpc_eps_abs: float = 1e-7
    mpc_eps_rel: float = 1e-7
    mpc_max_iter: int = 4000

    # weights, slip (launch) phase
    w_launch_engine_speed: float = 1.0
    w_launch_wheel_speed: float = 15.0
    w_launch_engine_torque: float = 0.0
    w_launch_clutch_torque: float = 0.0
    w_launch_engine_torque_rate: float = 0.1
    w_launch_clutch_torque_rate: float = 0.4
    w_launch_slip_speed: float = 0.0
    w_launch_slip_speed_rate: float = 0.0
    # weights, lock-up phase (no-lurch: slip speed and its rate to zero together)
    w_lockup_engine_speed: float = 0.2
    w_lockup_wheel_speed: float = 3.0
    w_lockup_engine_torque: float = 0.0
    w_lockup_clutch_torque: float = 0.0
    w_lockup_engine_torque_rate: float = 0.1
    w_lockup_clutch_torque_rate: float = 0.2
    w_lockup_slip_speed: float = 3.0
    w_lockup_slip_speed_rate: float = 10.0

    # -- ECU (nominal) --------------------------------------------------------------------------
    ecu_torque_lag_s: float = 0.02

    # -- supervisor -----------------------------------------------------------------------------
    idle_speed_rad_s: float = 83.8
    standby_gap_mm: float = 0.3
    launch_speed_min_rad_s: float = 100.0
    launch_speed_max_rad_s: float = 260.0
    engagement_time_max_s: float = 1.8
    engagement_time_min_s: float = 0.8
    engine_rise_time_s: float = 0.35
    clutch_jerk_time_s: float = 0.4
    slip_close_time_s: float = 0.5
    plan_freeze_s: float = 0.25
    launch_pedal_min_pct: float = 1.0
    launch_min_slip_rad_s: float = 20.0
    clutch_gate_slip_rad_s: float = 5.0
    launch_brake_release_pct: float = 2.0
    brake_abort_pct: float = 5.0
    lockup_entry_slip_rad_s: float = 20.0
    lockup_lead_s: float = 0.2
    lockup_push_rad_s2: float = 10.0
    lockup_push_max_rad_s: float = 1.0
    lock_slip_tol_rad_s: float = 2.5
    lock_slip_mean_tol_rad_s: float = 0.3
    lock_detect_steps: int = 6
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
    timing_window: int = 10000

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("int", int):
                if not isinstance(value, int) or isinstance(value, bool):
                    raise ValueError(f"TcuParams.{f.name}={value!r}: must be an integer")
            elif f.type in ("float", float):
                require_finite(f"TcuParams.{f.name}", value)
        positive = (
            "dt_s",
            "wheel_radius_m",
            "vehicle_mass_kg",
            "launch_speed_min_rad_s",
            "engagement_time_min_s",
            "engine_rise_time_s",
            "clutch_jerk_time_s",
            "slip_close_time_s",
            "close_rate_mm_s",
            "handback_rate_nm_s",
            "kisspoint_slew_mm_s",
            "idle_speed_rad_s",
        )
        for name in positive:
            require_positive(f"TcuParams.{name}", getattr(self, name))
        non_negative = (
            "rolling_coefficient",
            "ecu_torque_lag_s",
            "standby_gap_mm",
            "plan_freeze_s",
            "launch_pedal_min_pct",
            "launch_min_slip_rad_s",
            "clutch_gate_slip_rad_s",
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
        for name in non_negative:
            require_non_negative(f"TcuParams.{name}", getattr(self, name))
        for name in ("lock_detect_steps", "fault_recover_steps", "qp_fault_steps", "timing_window"):
            require_count(f"TcuParams.{name}", getattr(self, name), 1)
        if self.launch_speed_max_rad_s < self.launch_speed_min_rad_s:
            raise ValueError(
                f"TcuParams.launch_speed_max_rad_s={self.launch_speed_max_rad_s!r}: must be >= "
                f"launch_speed_min_rad_s={self.launch_speed_min_rad_s!r}"
            )
        if self.engagement_time_max_s < self.engagement_time_min_s:
            raise ValueError(
                f"TcuParams.engagement_time_max_s={self.engagement_time_max_s!r}: must be >= "
                f"engagement_time_min_s={self.engagement_time_min_s!r}"
            )
        if self.slip_close_time_s >= self.engagement_time_min_s:
            raise ValueError(
                f"TcuParams.slip_close_time_s={self.slip_close_time_s!r}: must be below "
                f"engagement_time_min_s={self.engagement_time_min_s!r}"
            )
        if 2.0 * self.engagement_time_min_s <= self.clutch_jerk_time_s:
            raise ValueError(
                f"TcuParams.clutch_jerk_time_s={self.clutch_jerk_time_s!r}: must be below twice "
                f"engagement_time_min_s={self.engagement_time_min_s!r}"
            )
        if not isinstance(self.est_model, TorqueModel):
            raise ValueError(f"TcuParams.est_model={self.est_model!r}: must be a TorqueModel")
        # Build every sub-parameter set once, so a bad combination fails here, by name.
        clutch = self.clutch_map_params()
        ident = self.ident_params()
        if not ident.lower_mm <= self.kisspoint_initial_mm <= ident.upper_mm:
            raise ValueError(
                f"TcuParams.kisspoint_initial_mm={self.kisspoint_initial_mm!r}: must lie in "
                f"[ident_lower_mm, ident_upper_mm] = [{ident.lower_mm}, {ident.upper_mm}]"
            )
        if ident.upper_mm >= clutch.x_cls_mm:
            raise ValueError(
                f"TcuParams.ident_upper_mm={ident.upper_mm!r}: must be below "
                f"clutch_x_cls_mm={clutch.x_cls_mm!r}"
            )
        if clutch.x_cls_mm + self.closed_margin_mm > clutch.stroke_max_mm:
            raise ValueError(
                f"TcuParams.closed_margin_mm={self.closed_margin_mm!r}: x_cls + margin must not "
                f"exceed clutch_stroke_max_mm={clutch.stroke_max_mm!r}"
            )
        self.estimator_params()
        self.driveline_params()
        self.mpc_params()
        for phase in (MpcPhase.SLIP, MpcPhase.LOCKUP):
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
        return self.clutch_x_cls_mm + self.closed_margin_mm

    def standstill_load_nm(self, road_slope_rad: float) -> float:
        """Nominal grade + rolling part of T_w (8) at the wheels [Nm]: m g R_w (sin + f cos).

        What a standing car needs at the wheels to move forward once the brake is released.
        """
        weight = self.vehicle_mass_kg * GRAVITY_M_S2 * self.wheel_radius_m
        return weight * (
            math.sin(road_slope_rad) + self.rolling_coefficient * math.cos(road_slope_rad)
        )

    # -- sub-parameter sets -------------------------------------------------------------------
    def clutch_map_params(self) -> ClutchMapParams:
        """The nominal clutch map (1)-(3)."""
        return ClutchMapParams(
            n_pairs=self.clutch_n_pairs,
            radius_m=self.clutch_radius_m,
            mu=self.clutch_mu,
            beta_s_per_rad=self.clutch_beta_s_per_rad,
            force_max_n=self.clutch_force_max_n,
            x_cls_mm=self.clutch_x_cls_mm,
            stroke_max_mm=self.clutch_stroke_max_mm,
            mu_sat_min=self.clutch_mu_sat_min,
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
            speed_process_std_rad_s=self.est_speed_process_std_rad_s,
            model=self.est_model,
            initial_torque_std_nm=self.est_initial_torque_std_nm,
            initial_rate_std_nm_s=self.est_initial_rate_std_nm_s,
        )

    def ident_params(self) -> IdentParams:
        """The trust-region identification (17)-(20) (x_cls from the clutch map)."""
        return IdentParams(
            lower_mm=self.ident_lower_mm,
            upper_mm=self.ident_upper_mm,
            window_samples=self.ident_window_samples,
            slot_samples=self.ident_slot_samples,
            max_iterations=self.ident_max_iterations,
            initial_radius_mm=self.ident_initial_radius_mm,
            step_tol_mm=self.ident_step_tol_mm,
            min_slip_rad_s=self.ident_min_slip_rad_s,
            xcls_margin_mm=self.ident_xcls_margin_mm,
            min_samples=self.ident_min_samples,
            engaged_torque_nm=self.ident_engaged_torque_nm,
            min_engaged_samples=self.ident_min_engaged_samples,
            min_position_span_mm=self.ident_min_position_span_mm,
            max_estimate_std_mm=self.ident_max_estimate_std_mm,
        )

    def driveline_params(self) -> DrivelineParams:
        """The nominal slip-phase driveline (4)-(5) of the MPC's model (9), J_v by (7)."""
        return DrivelineParams.from_vehicle(
            vehicle_mass_kg=self.vehicle_mass_kg,
            wheel_radius_m=self.wheel_radius_m,
            j_ef_kg_m2=self.j_ef_kg_m2,
            b_e_nm_s_rad=self.b_e_nm_s_rad,
            b_g_nm_s_rad=self.b_g_nm_s_rad,
            r1=self.r1,
            rd=self.rd,
        )

    def mpc_params(self) -> MpcParams:
        """Horizons, constraints (10)-(14), slack weight and solver accuracy of the MPC."""
        return MpcParams(
            dt_s=self.dt_s,
            prediction_horizon=self.mpc_prediction_horizon,
            control_horizon=self.mpc_control_horizon,
            engine_torque_min_nm=self.mpc_engine_torque_min_nm,
            engine_torque_max_nm=self.mpc_engine_torque_max_nm,
            clutch_torque_min_nm=self.mpc_clutch_torque_min_nm,
            clutch_torque_max_nm=self.mpc_clutch_torque_max_nm,
            engine_torque_rate_max_nm_per_step=self.mpc_engine_torque_rate_max_nm_per_step,
            engine_speed_min_rad_s=self.mpc_engine_speed_min_rad_s,
            engine_speed_max_rad_s=self.mpc_engine_speed_max_rad_s,
            clutch_speed_min_rad_s=self.mpc_clutch_speed_min_rad_s,
            slack_weight=self.mpc_slack_weight,
            osqp_eps_abs=self.mpc_eps_abs,
            osqp_eps_rel=self.mpc_eps_rel,
            osqp_max_iter=self.mpc_max_iter,
        )

    def weights(self, phase: MpcPhase) -> MpcWeights:
        """The weights of (15) for a phase (SLIP = LAUNCH state, LOCKUP = LOCKUP state)."""
        phase = MpcPhase(phase)
        if phase is MpcPhase.ENGAGED:
            raise ValueError(
                "TcuParams.weights: the MPC does not run in ENGAGED (the clutch is locked and "
                "the slip-phase model (4)-(5) does not hold); only SLIP and LOCKUP have weights"
            )
        p = "launch" if phase is MpcPhase.SLIP else "lockup"

        def w(name: str) -> float:
            return getattr(self, f"w_{p}_{name}")

        return MpcWeights(
            output=(w("engine_speed"), w("wheel_speed")),
            input=(w("engine_torque"), w("clutch_torque")),
            input_rate=(w("engine_torque_rate"), w("clutch_torque_rate")),
            slip_speed=w("slip_speed"),
            slip_speed_rate=w("slip_speed_rate"),
        )
