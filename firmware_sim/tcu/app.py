"""The TCU application: one 10 ms step of the paper's joint structure (Fig. 4), no CAN.

`TcuApp(params).step(TcuInputs) -> TcuOutputs`, per step (after the input checks of
`firmware_sim.tcu.input_check`):

1. estimate the clutch torque T_fc with the Kalman filter on (4)/(16b) from the ECU's actual
   engine torque and engine speed (`ClutchTorqueKalman`, delay-aware: the estimate is the mean
   torque over the frame the speed sample closes, [t_k-1, t_k]; its known input besides the
   engine torque is the change of the clutch torque that the TCU's own clutch command makes
   through the actuator and the map, `ClutchTorquePredictor`, given after stage 4); the
   wheel speed with the observer on (5) (`WheelSpeedObserver`); the vehicle's mass
   (`VehicleMassEstimator`), the speed sensors' noise (`SensorNoise`, fused at by both filters);
2. the clutch's kiss point and friction scale (`ClutchAdaptation`): in the slip phase the
   frame's (x_to, slip, T_fc estimate) feed the 2-D trust region per slot; at standstill the
   learning (LEARNING) and the drag monitor (IDLE) run;
3. the `Supervisor`: state, fault, launch references;
4. in LAUNCH and LOCKUP, the MPC (9)-(15) with that state's weights (switching weights only
   rewrites OSQP's P values) on the model of the estimated vehicle mass
   (`firmware_sim.tcu.control_model`), the road load T_w (the TCU's, below) as measured
   disturbance and the plan's feed-forward torques as input targets (`InputFeedForward`); the
   clutch-torque set-point changes by at most the jerk-bounded step of
   `VehicleMassEstimator.torque_step_nm` per step;
5. the clutch map inverse of (1)-(2) turns the MPC's T_fc set-point into a throwout-bearing
   command with the identified kiss point and friction (how identification closes the loop);
   the engine torque set-point becomes the OVERRIDE torque request.

Timing of the loop (the rig's lockstep order): the ECU has already applied this step's engine
torque T_e,k (reported in the inputs, acting over [t_k, t_k+1]); the torque request sent now acts
from t_k+1 on, through the ECU's build-up (rate limit and first-order lag). The TCU therefore
(a) starts the MPC from the state predicted to t_k+1 with the model (9) and the inputs already
applied over [t_k, t_k+1] (T_e,k and the previous clutch set-point: the actuator lag makes the
new clutch command act mostly after t_k+1 too), so the MPC's first move is the input over
[t_k+1, t_k+2]; (b) asks the ECU for the torque that its nominal lag turns into that first move
in one step, R = T_e,k + (T_e* - T_e,k) / (1 - exp(-dt / lag)), which stays within the ECU's
rate limit because |T_e* - T_e,k| <= 20 Nm by (12). The request is what the TCU sends, so the
limits (10) and (12) hold for it too: R_k within [-73, 320] Nm and within 20 Nm of the last
request R_k-1 (less the request's resolution on the bus, so the rounded values keep it). Through
the inversion these are bounds on T_e*, handed to the MPC as bounds on its first engine move
(`LaunchMpc.solve(first_engine_bounds_nm=...)`), so the move is the optimum under them. The
first request of a launch starts within 20 Nm of the torque the ECU applies, the hand-back
(ENGAGED) within 20 Nm of the last request.

The road load T_w of (8) is the TCU's own: the grade, rolling and aerodynamic torque at the
estimated mass and the measured slope (`VehicleMassEstimator.road_load_nm`; the plant's
LoadTorque is not read, a real TCU has no such sensor). The standing car: the Coulomb parts of
(8) (rolling resistance, brake) hold a standing wheel but cannot push it backwards, which the
linear model (5) cannot express; at standstill T_w is the grade's torque alone (the rolling
resistance holds either way, so a mass error within it neither rolls the car back nor lurches
it forward), and a wheel speed reading within the noise band counts as zero. With that, the
soft constraint (14) w_c >= 0 makes the MPC pre-load the clutch against the grade as the launch
starts (hill hold), and sensor noise on a standing wheel does not look like roll-back.

Shaped for a C port: no wall clock (the node that runs the firmware measures the step time), no
exception on the hot path (a missing or non-finite input, or an MPC that cannot run, is a status
or fault code in the outputs). The step is its stages, one method each.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from firmware_sim._checks import require
from firmware_sim.tcu.adaptation import ClutchAdaptation
from firmware_sim.tcu.closing import close_command_mm
from firmware_sim.tcu.clutch_dynamics import ClutchTorquePredictor
from firmware_sim.tcu.clutch_fit import ClutchFit
from firmware_sim.tcu.clutch_map import clutch_torque_scalar_nm, throwout_for_torque_scalar_mm
from firmware_sim.tcu.control_model import ControlModels
from firmware_sim.tcu.estimator import ClutchTorqueKalman
from firmware_sim.tcu.input_check import InputCheck, InputDebounce, check_inputs
from firmware_sim.tcu.io import TcuInputs, TcuOutputs
from firmware_sim.tcu.mpc import MpcProblem, MpcSolution
from firmware_sim.tcu.noise import SensorNoise
from firmware_sim.tcu.params import TcuParams
from firmware_sim.tcu.records import (
    SPEED_REF_MAX_RAD_S,
    Commands,
    Sensed,
    measured_refs,
    number,
)
from firmware_sim.tcu.references import ramp_towards
from firmware_sim.tcu.request import first_move_bounds, request_window
from firmware_sim.tcu.supervisor import MPC_PHASE, Supervisor, SupervisorInputs, SupervisorOutputs
from firmware_sim.tcu.tracking import TrackingMonitor
from firmware_sim.tcu.wheel_observer import WheelSpeedObserver
from firmware_sim.values import IdentStatus, QpStatus, TcuState, TorqueRequestMode

__all__ = ["TcuApp"]

_DRIVING = (TcuState.LAUNCH, TcuState.LOCKUP, TcuState.ENGAGED)


class TcuApp:
    """The TCU firmware: `step(TcuInputs) -> TcuOutputs` every 10 ms (see the module doc)."""

    def __init__(self, params: TcuParams | None = None) -> None:
        p = TcuParams() if params is None else params
        require(isinstance(p, TcuParams), "params", p, "be a TcuParams")
        self.params = p
        self._clutch = p.clutch_map
        self._kalman = ClutchTorqueKalman(p.estimator_params())
        self._torque_model = ClutchTorquePredictor(p.actuator, p.clutch_map, p.dt_s)
        self._wheel_observer = WheelSpeedObserver(
            p.wheel_observer, p.driveline_params(), p.dt_s, p.wheel_standstill_rad_s
        )
        self._last_sample = (math.nan, math.nan)  # (slip, throwout position) of the last step
        self._adapt = ClutchAdaptation(p)
        self._weights = {phase: p.weights(phase) for phase in MPC_PHASE.values()}
        self._mass = p.mass_estimator()
        obs = p.wheel_observer
        self._noise = SensorNoise(
            p.est_speed_noise_std_rad_s,
            obs.clutch_speed_noise_std_rad_s,
            obs.wheel_speed_noise_std_rad_s,
        )
        self._models = ControlModels(p)
        self._model = self._models.get(p.vehicle_mass_kg)
        self._supervisor = Supervisor(p)
        self._debounce = InputDebounce(p.input_debounce_steps)
        self._tracking = TrackingMonitor(p)
        self._lag_gain = (
            1.0 if p.ecu_torque_lag_s == 0.0 else -math.expm1(-p.dt_s / p.ecu_torque_lag_s)
        )
        self._step_index = 0
        self._fresh = (True, True)  # this step's ECU and driveline frames are new
        self._engine_torque_nm = 0.0  # the engine torque of the last step (as used)
        self._x_cmd_mm = 0.0
        self._tfc_sp_nm = 0.0
        self._clutch_jerk = p.clutch_jerk_margin * p.plan_jerk_m_s3  # the last plan's limit
        self._te_sp_nm = math.nan
        self._request_nm = 0.0
        self._request_active = False  # the last step sent a torque request (mode not NONE)
        self._handback_done = True
        self._qp_fallback = False
        self._last_problem: MpcProblem | None = None
        self._mpc_fresh = True
        self._ident_result: ClutchFit | None = None
        self._ident_slots = 0
        self._clutch_gate_open = False
        # reference sample times: now, and the predicted outputs y(1..P) at t_k+2 .. t_k+P+1
        self._ref_offsets_s = p.dt_s * np.r_[0.0, np.arange(2, p.mpc.prediction_horizon + 2)]
        # the inputs u(0..P-1) act over [t_k+1+i, t_k+2+i]: their targets at the midpoints
        self._input_offsets_s = p.dt_s * (1.5 + np.arange(p.mpc.prediction_horizon))
        # both, for one evaluation of the plan per step: references first, then input times
        self._plan_offsets_s = np.concatenate([self._ref_offsets_s, self._input_offsets_s])
        self._plan_offsets = self._plan_offsets_s.tolist()  # as floats, for the scalar pass
        self._n_ref = len(self._ref_offsets_s)
        self._ref_now = (0.0, 0.0)
        self._state_commands = {
            TcuState.IDLE: self._idle,
            TcuState.LAUNCH: self._slip_phase,
            TcuState.LOCKUP: self._slip_phase,
            TcuState.ENGAGED: self._engaged,
            TcuState.OPENING: self._open,
            TcuState.FAULT: self._open,
            TcuState.LEARNING: self._learn,
        }

    # -- read-only views ----------------------------------------------------------------------
    @property
    def state(self) -> TcuState:
        return self._supervisor.state

    @property
    def time_s(self) -> float:
        """TCU time of the next step [s] (step index times dt)."""
        return self._step_index * self.params.dt_s

    @property
    def kisspoint_estimate_mm(self) -> float:
        return self._adapt.kiss_estimate_mm

    @property
    def kisspoint_used_mm(self) -> float:
        """The kiss-point the clutch map inverse uses (the estimate, slew-limited)."""
        return self._adapt.kiss_used_mm

    @property
    def adaptation(self) -> ClutchAdaptation:
        """The kiss point and friction: their learning, identification and drag monitor."""
        return self._adapt

    @property
    def last_mpc_problem(self) -> MpcProblem | None:
        """The data the MPC was given in the last step in which it ran (replays, benchmarks)."""
        return self._last_problem

    @property
    def engine_torque_setpoint_nm(self) -> float:
        """The MPC's engine-torque move T_e* of this step (NaN when the MPC did not run)."""
        return self._te_sp_nm

    @property
    def supervisor(self) -> Supervisor:
        return self._supervisor

    # -- the step -----------------------------------------------------------------------------
    def step(self, inputs: TcuInputs) -> TcuOutputs:
        """One 10 ms step (see the module docstring); never raises on the inputs' values."""
        require(isinstance(inputs, TcuInputs), "inputs", inputs, "be a TcuInputs")
        time_s = self._step_index * self.params.dt_s
        self._step_index += 1
        fresh = (
            inputs.ecu_valid and inputs.ecu_fresh,
            inputs.driveline_valid and inputs.driveline_fresh,
        )
        inputs = self._debounce.step(inputs)  # isolated losses bridged, lasting ones kept
        self._measure_noise(inputs, fresh)
        if not fresh[0] and self._kalman.initialised:
            # no new ECU frame: the torque the ECU applies now, from its nominal lag
            inputs = dataclasses.replace(inputs, engine_torque_nm=self._expected_engine_torque())
        self._fresh = fresh
        # the debounce's finiteness checks, when these are the inputs it checked
        check = check_inputs(inputs, self._debounce.finite_of(inputs))
        sensed = self._estimate(inputs, check, time_s)
        self._mass.step(
            all(fresh)
            and inputs.vehicle_valid
            and number(inputs.brake_pedal_pct) <= 0.0
            and self._supervisor.state in _DRIVING,
            number(inputs.engine_torque_nm),
            number(inputs.engine_speed_rad_s),
            number(inputs.wheel_speed_rad_s),
            number(inputs.road_slope_rad),
        )
        # the bearing measured now against the command of the previous step (still in _x_cmd_mm)
        tracking = self._tracking.step(
            self._x_cmd_mm, inputs.throwout_pos_mm, inputs.driveline_valid
        )
        self._identify(inputs, sensed)
        events = self._adapt.standstill_events(
            inputs,
            self._supervisor.state,
            self._x_cmd_mm,
            (sensed.torque_estimate_nm, sensed.slip_rad_s),
            sensed.check.ok and self._kalman.initialised,
            self._torque_model.position_mm,
        )
        sup = self._supervise(inputs, sensed, tracking, events)
        self._qp_fallback = False
        self._te_sp_nm = math.nan
        self._engine_torque_nm = inputs.engine_torque_nm
        p = self.params
        adapt = self._adapt
        adapt.slew(abs(number(inputs.wheel_speed_rad_s)) < p.wheel_standstill_rad_s)
        commands = self._state_commands[sup.state](inputs, sensed, sup)
        increment = self._torque_model.increment_nm(  # advances the bearing model in any state
            self._x_cmd_mm, adapt.kiss_used_mm, sensed.slip_rad_s, adapt.scale_used
        )
        learning = sup.state is TcuState.LEARNING and not adapt.predicts_torque
        self._kalman.set_increment(0.0 if learning else increment)
        self._request_active = commands.torque_request_mode is not TorqueRequestMode.NONE
        if self._request_active:
            self._request_nm = commands.torque_request_nm
        return self._outputs(sensed, sup, commands)

    def _measure_noise(self, inputs: TcuInputs, fresh: tuple[bool, bool]) -> None:
        """The speed sensors' noise from their samples into the filters that fuse them."""
        noise = self._noise
        noise.update(
            number(inputs.engine_speed_rad_s),
            number(inputs.clutch_speed_rad_s),
            number(inputs.wheel_speed_rad_s),
            *fresh,
        )
        self._kalman.set_speed_noise(noise.engine.std)
        self._adapt.noise_ratio = noise.engine.std / self.params.est_speed_noise_std_rad_s
        self._wheel_observer.set_speed_noise(noise.wheel.std, noise.clutch.std)

    def _expected_engine_torque(self) -> float:
        """The engine torque the ECU applies now when its frame is missing: the last one
        moved towards the TCU's last request through the ECU's nominal lag, within the rate
        (12); the last one itself without a request."""
        te = self._engine_torque_nm
        if not self._request_active:
            return te
        rate = self.params.mpc.engine_torque_rate_max_nm_per_step
        step = self._lag_gain * (self._request_nm - te)
        return te + min(max(step, -rate), rate)

    def _estimate(self, inputs: TcuInputs, check: InputCheck, time_s: float) -> Sensed:
        """Stage 1: the clutch-torque estimate (16b), Kalman filter on the engine side (4)."""
        w_e, w_c = number(inputs.engine_speed_rad_s), number(inputs.clutch_speed_rad_s)
        fresh_ecu, fresh_driveline = self._fresh
        if check.ecu_ok and (fresh_ecu or not self._kalman.initialised):
            est = self._kalman.update(inputs.engine_torque_nm, w_e)
            engine_speed, torque = est.speed_rad_s, est.torque_nm
        elif check.ecu_ok:  # a lost frame: the filter's prediction, no measurement update
            est = self._kalman.predict(inputs.engine_torque_nm)
            engine_speed, torque = est.speed_rad_s, est.torque_nm
            w_e = engine_speed
        else:
            self._kalman.reset()
            engine_speed, torque = w_e, math.nan
        load = self._road_load(inputs)
        if fresh_driveline or not inputs.driveline_valid:
            wheel = math.nan  # the measurement update below, after the slip
        else:  # a lost frame: the observer's prediction, the clutch speed through the ratio
            wheel = self._wheel_observer.predict(torque, load)
            if math.isfinite(wheel):
                w_c = wheel * self._wheel_observer.ratio
        slip, x_to = w_e - w_c, number(inputs.throwout_pos_mm)
        self._torque_model.observe(x_to)
        last_slip, last_x = self._last_sample
        self._last_sample = (slip, x_to)
        if fresh_driveline or not inputs.driveline_valid:
            wheel = self._wheel_observer.update(
                number(inputs.wheel_speed_rad_s) if inputs.driveline_valid else math.nan,
                w_c,
                torque,
                load,
            )
        # NaN if either sample is missing: such a frame is not used by the identification
        return Sensed(
            check,
            time_s,
            engine_speed,
            torque,
            slip,
            0.5 * (slip + last_slip),
            0.5 * (x_to + last_x),
            wheel,
        )

    def _road_load(self, inputs: TcuInputs) -> float:
        """T_w of (8): `VehicleMassEstimator.road_load_nm` (NaN without a valid slope)."""
        wheel = number(inputs.wheel_speed_rad_s)
        slope = number(inputs.road_slope_rad) if inputs.vehicle_valid else math.nan
        return self._mass.road_load_nm(wheel if math.isfinite(wheel) else 0.0, slope)

    def _identify(self, inputs: TcuInputs, sensed: Sensed) -> None:
        """Stage 2: identification on the slip-phase frames (the frame that ends now results
        from the previous step's command, in the previous step's state): the torque estimate
        is the frame's mean, and so are the position and slip it is paired with."""
        if self._supervisor.state in MPC_PHASE and sensed.check.ok:
            result = self._adapt.identify(
                sensed.frame_throwout_mm, sensed.frame_slip_rad_s, sensed.torque_estimate_nm
            )
            if result is not None:
                self._ident_result = result
                self._ident_slots += 1

    def _supervise(
        self,
        inputs: TcuInputs,
        sensed: Sensed,
        tracking: bool,
        events: tuple[bool, bool, bool],
    ) -> SupervisorOutputs:
        """Stage 3: the state machine; a new launch starts a fresh window and plan, a learning
        that ends is fitted."""
        learn_start, learning_done, drag = events
        sup = self._supervisor.step(
            SupervisorInputs(
                time_s=sensed.time_s,
                engine_speed_rad_s=sensed.engine_speed_rad_s,
                clutch_speed_rad_s=inputs.clutch_speed_rad_s,
                slip_rad_s=sensed.slip_rad_s,
                slip_measured=all(self._fresh),
                accel_pedal_pct=inputs.accel_pedal_pct,
                brake_pedal_pct=inputs.brake_pedal_pct,
                road_slope_rad=number(inputs.road_slope_rad),
                launch_request=bool(inputs.launch_request),
                throwout_pos_mm=inputs.throwout_pos_mm,
                inputs=sensed.check,
                qp_fallback=self._qp_fallback,
                tracking_fault=tracking,
                learn_start=learn_start,
                learning_done=learning_done,
                drag=drag,
            )
        )
        adapt = self._adapt
        if sup.entered and sup.state is TcuState.LEARNING:
            adapt.start_learning(inputs.brake_pedal_pct, number(inputs.road_slope_rad))
        elif (
            sup.entered
            and sup.previous_state is TcuState.LEARNING
            and (sup.state is not TcuState.LAUNCH)
        ):
            adapt.end_learning(interrupted=False)
        if sup.entered and sup.state is TcuState.LAUNCH:
            # A new engagement: fresh identification window (estimate kept; a learning under
            # way ends with its best estimate), fresh MPC plan.
            adapt.on_launch()
            self._use_model()
            self._model.mpc.reset()
            self._mpc_fresh = True
            self._tfc_sp_nm = 0.0
            self._clutch_gate_open = False
        if sup.state in MPC_PHASE and sensed.slip_rad_s > self.params.clutch_gate_slip_rad_s:
            self._clutch_gate_open = True
        return sup

    # -- stage 4: the commands of each state ------------------------------------------------------
    def _slip_phase(self, inputs: TcuInputs, sensed: Sensed, sup: SupervisorOutputs) -> Commands:
        """LAUNCH, LOCKUP: the MPC (4) and the clutch map inverse (5); OVERRIDE request."""
        p = self.params
        te_now = inputs.engine_torque_nm
        req_lo, req_hi = self._request_window(te_now)
        bounds = first_move_bounds(
            te_now, req_lo, req_hi, self._lag_gain, p.mpc.engine_torque_rate_max_nm_per_step
        )
        if sup.state is TcuState.LAUNCH:
            self._use_model()
        sol = self._run_mpc(inputs, sup, sensed, bounds)
        self._qp_fallback = sol.status is not QpStatus.OPTIMAL
        request = te_now + (self._te_sp_nm - te_now) / self._lag_gain
        request = min(max(request, req_lo), req_hi)
        self._x_cmd_mm = throwout_for_torque_scalar_mm(
            self._tfc_sp_nm,
            self._adapt.kiss_used_mm,
            sensed.slip_rad_s,
            self._clutch,
            standby_gap_mm=p.standby_gap_mm,
            friction_scale=self._adapt.scale_used,
        )
        return Commands(
            torque_request_mode=TorqueRequestMode.OVERRIDE,
            torque_request_nm=request,
            qp_status=sol.status,
            qp_iterations=sol.iterations,
            slack=sol.slack if math.isfinite(sol.slack) else 0.0,
            engine_speed_ref_rad_s=min(self._ref_now[0], SPEED_REF_MAX_RAD_S),
            clutch_speed_ref_rad_s=min(self._ref_now[1], SPEED_REF_MAX_RAD_S),
        )

    def _use_model(self) -> None:
        """The MPC's model at the mass estimate's model mass (a new one starts afresh)."""
        mass = self._mass.model_mass_kg
        if mass != self._model.mass_kg:
            self._model = self._models.get(mass)
            self._model.mpc.reset()

    def _request_window(self, te_now: float) -> tuple[float, float]:
        """`request_window` from the last request (the applied torque if none was sent)."""
        origin = self._request_nm if self._request_active else te_now
        return request_window(origin, self.params)

    def _engaged(self, inputs: TcuInputs, sensed: Sensed, sup: SupervisorOutputs) -> Commands:
        """ENGAGED: clutch ramped closed, torque request ramped to the driver's demand."""
        p = self.params
        window = self._request_window(inputs.engine_torque_nm)
        if sup.entered:
            # Bumpless hand-back: start from the torque the ECU applies now.
            self._request_nm = inputs.engine_torque_nm
            self._handback_done = False
        kiss, scale = self._adapt.kiss_used_mm, self._adapt.scale_used
        step_nm = self._mass.torque_step_nm(self._clutch_jerk)
        self._x_cmd_mm = close_command_mm(self._x_cmd_mm, kiss, scale, self._clutch, p, step_nm)
        mode, request = TorqueRequestMode.NONE, 0.0
        if not self._handback_done:
            demand = inputs.driver_torque_demand_nm
            self._request_nm = ramp_towards(self._request_nm, demand, p.handback_rate_nm_s * p.dt_s)
            # within the rate (12) of the last request (the launch's, in the first step)
            self._request_nm = min(max(self._request_nm, window[0]), window[1])
            if abs(self._request_nm - demand) <= p.handback_tol_nm:
                self._handback_done = True
            else:
                mode, request = TorqueRequestMode.OVERRIDE, self._request_nm
        # What the clutch can hold locked at the command, within (11) (a friction above nominal)
        capacity = clutch_torque_scalar_nm(self._x_cmd_mm, kiss, 0.0, self._clutch, scale)
        self._tfc_sp_nm = min(capacity, p.mpc.clutch_torque_max_nm)
        we_ref, wc_ref = measured_refs(inputs, sensed)
        return Commands(mode, request, engine_speed_ref_rad_s=we_ref, clutch_speed_ref_rad_s=wc_ref)

    def _idle(self, inputs: TcuInputs, sensed: Sensed, sup: SupervisorOutputs) -> Commands:
        """IDLE: the clutch waits at standby below the kiss-point (at the learning's start while
        one is due: `ClutchAdaptation.park_mm`); no torque request."""
        self._x_cmd_mm = self._adapt.park_mm()
        self._tfc_sp_nm = 0.0
        we_ref, wc_ref = measured_refs(inputs, sensed)
        return Commands(engine_speed_ref_rad_s=we_ref, clutch_speed_ref_rad_s=wc_ref)

    def _learn(self, inputs: TcuInputs, sensed: Sensed, sup: SupervisorOutputs) -> Commands:
        """LEARNING: the bearing where the learning puts it; no torque request."""
        self._x_cmd_mm = self._adapt.learning.command_mm
        self._tfc_sp_nm = 0.0
        we_ref, wc_ref = measured_refs(inputs, sensed)
        return Commands(engine_speed_ref_rad_s=we_ref, clutch_speed_ref_rad_s=wc_ref)

    def _open(self, inputs: TcuInputs, sensed: Sensed, sup: SupervisorOutputs) -> Commands:
        """OPENING, FAULT: clutch fully open, torque request released."""
        self._x_cmd_mm = 0.0
        self._tfc_sp_nm = 0.0
        we_ref, wc_ref = measured_refs(inputs, sensed)
        return Commands(engine_speed_ref_rad_s=we_ref, clutch_speed_ref_rad_s=wc_ref)

    def _run_mpc(
        self,
        inputs: TcuInputs,
        sup: SupervisorOutputs,
        sensed: Sensed,
        first_bounds: tuple[float, float],
    ) -> MpcSolution:
        """The MPC from the state predicted to t_k+1 (module doc); sets the set-points."""
        p = self.params
        assert sup.phase is not None and sup.plan is not None
        model = self._model
        model.mpc.set_weights(self._weights[sup.phase])
        wheel = sensed.wheel_speed_rad_s
        load = self._road_load(inputs)
        standstill = abs(wheel) < p.wheel_standstill_rad_s
        if standstill:
            wheel = 0.0
        te_now = inputs.engine_torque_nm
        # x(t_k+1) by (9): A_d x + B_d u, A_d's product in scalars (A_d of (4)-(5) is diagonal,
        # its products single ones, as in numpy's), B_d's numpy's (sums of two products)
        w_e = sensed.engine_speed_rad_s
        bu_e, bu_w = (model.b_d @ np.array([te_now, self._tfc_sp_nm, load])).tolist()
        (a_ee, a_ew), (a_we, a_ww) = model.a_d_values
        x_next = [a_ee * w_e + a_ew * wheel + bu_e, a_we * w_e + a_ww * wheel + bu_w]
        if standstill:
            x_next[1] = max(x_next[1], 0.0)  # a held wheel does not roll back
        # The plan at the reference times (now, reported, and the predicted outputs y(1..P) at
        # t_k+2 .. t_k+P+1) and at the input times, in one scalar pass over the horizon.
        t_k = sensed.time_s
        samples = sup.plan.samples([t_k + offset for offset in self._plan_offsets])
        n_ref = self._n_ref
        self._ref_now = samples[0][:2]
        ratio = p.total_ratio
        reference: list[float] = []
        for r_e, r_c, _, _ in samples[1:n_ref]:
            reference += (r_e, r_c / ratio)
        targets = model.feedforward.targets_flat(samples[n_ref:], load)
        u_prev = (te_now, self._tfc_sp_nm)
        data = model.mpc.data_of(x_next, u_prev, load, reference, targets)
        reference_array, target_array = model.mpc.trajectories_of(data)
        self._last_problem = MpcProblem(
            self._weights[sup.phase],
            (x_next[0], x_next[1]),
            u_prev,
            load,
            reference_array,
            self._mpc_fresh,
            first_bounds,
            target_array,
        )
        self._mpc_fresh = False
        # Non-finite data reaching the QP come back as status ERROR with a bounded fallback.
        sol = model.mpc.solve_data(data, first_bounds[0], first_bounds[1])
        self._te_sp_nm = sol.engine_torque_nm
        # Gate (see TcuParams.clutch_gate_slip_rad_s): no clutch torque before a positive slip.
        tfc = sol.clutch_torque_nm if self._clutch_gate_open else 0.0
        last = self._tfc_sp_nm
        self._clutch_jerk = p.clutch_jerk_margin * sup.plan.jerk_m_s3
        step = self._mass.torque_step_nm(self._clutch_jerk)
        tfc = min(max(tfc, last - step), last + step)  # the engine torque closes the slip
        self._tfc_sp_nm = tfc
        return sol

    # -- stage 5: the outputs ---------------------------------------------------------------------
    def _outputs(self, sensed: Sensed, sup: SupervisorOutputs, cmd: Commands) -> TcuOutputs:
        result = self._ident_result
        if result is None:
            ident_status, ident_iter, ident_rms = IdentStatus.NO_DATA, 0, 0.0
        else:
            ident_status = result.status
            ident_iter = result.iterations
            ident_rms = result.residual_rms_nm if math.isfinite(result.residual_rms_nm) else 0.0
        tfc_hat = sensed.torque_estimate_nm
        check = sensed.check
        return TcuOutputs(
            state=sup.state,
            throwout_cmd_mm=self._x_cmd_mm,
            clutch_torque_setpoint_nm=self._tfc_sp_nm,
            torque_request_nm=cmd.torque_request_nm,
            torque_request_mode=cmd.torque_request_mode,
            clutch_torque_estimate_nm=tfc_hat if math.isfinite(tfc_hat) else 0.0,
            engine_speed_ref_rad_s=cmd.engine_speed_ref_rad_s,
            clutch_speed_ref_rad_s=cmd.clutch_speed_ref_rad_s,
            kisspoint_estimate_mm=self._adapt.kiss_estimate_mm,
            ident_status=ident_status,
            ident_iterations=ident_iter,
            ident_residual_rms_nm=ident_rms,
            ident_window_samples=self._adapt.ident.window_size,
            ident_slots=self._ident_slots,
            qp_status=cmd.qp_status,
            qp_iterations=cmd.qp_iterations,
            slack=cmd.slack,
            fault=sup.fault,
            fault_ecu_timeout=check.ecu_timeout,
            fault_plant_timeout=check.plant_timeout,
            fault_driver_timeout=check.driver_timeout,
            fault_qp_fallback=self._qp_fallback,
            fault_stall_risk=sup.stall_risk,
            learn_state=self._adapt.state,
            kisspoint_used_mm=self._adapt.kiss_used_mm,
            friction_scale=self._adapt.scale_used,
            kisspoint_std_mm=min(self._adapt.kiss_std_mm, 4.0),
            learn_count=self._adapt.learn_count,
            vehicle_mass_kg=self._mass.mass_kg,
            vehicle_mass_std_kg=self._mass.std_kg,
            model_mass_kg=self._model.mass_kg,
            mass_windows=self._mass.windows,
        )
