"""Launch supervisor: the TCU's state machine, the launch references and the per-state rules.

States (`TcuState`, values of the DBC):

    IDLE ---(launch request, pedal)---> LAUNCH ---(slip small / near plan end)---> LOCKUP
      ^                                  |  |                                        |
      |                  (abort, stall)  |  +------------------(abort, stall)--------+
      |                                  v                                           v
      +----(bearing open)----------- OPENING <---(braking / engine slow)----------- ENGAGED
                                                                 (locked for a few samples)
    any state --(an input invalid, QP failing)--> FAULT --(inputs valid again)--> IDLE

- IDLE: clutch at standby just below the kiss-point estimate, no torque request (the ECU holds
  idle).
- LAUNCH (slip phase): the MPC (9)-(15) runs with the slip weights on the references of a
  `LaunchPlan`; the TCU owns the engine torque (OVERRIDE), taken over from the ECU's actual
  torque (bumpless).
- LOCKUP: the last part of the slip phase; the MPC's lock-up weights drive the slip speed and
  its rate to zero together (no lurch).
- ENGAGED: locked. The clutch is ramped to fully closed and the torque request is ramped to the
  driver's demand, then released (`ramp_towards`).
- OPENING: launch aborted (pedal released, brake pressed), stall risk, or the car braking to a
  stop in gear: the clutch opens fully and fast, the torque request is released; back to IDLE
  once the bearing is measured open. (Fully open: that is also when the plant starts a new
  engagement, with its possibly drifted kiss-point.)
- FAULT: a needed input is invalid (timed out or not finite) or the MPC keeps failing: torque
  request released, clutch to the safe (open) position; IDLE after `fault_recover_steps` valid
  steps.

The references (`LaunchPlan.references`), with t measured from the launch start for the engine
and t_c from the clutch start (the brake released) for the clutch, T the planned engagement time
(counted from the clutch start) and w_L the launch speed (both from the pedal):

    w_c_ref  = w_c0 + a_c g(t_c),  g = t_c^2 / (2 tau) (t_c < tau),  t_c - tau / 2 (t_c >= tau)
    w_hold   = w_e0 + (w_L - w_e0) S(t / T_rise)
    b        = S((t_c - (T - L)) / L)
    w_e_ref  = (1 - b) w_hold + b w_c_ref                       (t_c <= T)
             = w_c_ref - min(k_push (t_c - T), s_push)           (t_c > T)

with S the smoothstep 3s^2 - 2s^3 (clipped to [0, 1]) and a_c = (w_L - w_c0) / (T - tau / 2),
so that w_c_ref(T) = w_L. The clutch-speed reference starts with zero acceleration (jerk-limited
start, tau = clutch_jerk_time_s) and ends on the vehicle's acceleration a_c; the engine rises to
the launch speed in T_rise and is blended onto the clutch reference over the last L =
slip_close_time_s. The slip reference (1 - b)(w_hold - w_c_ref) and its derivative are both
zero at T (b(T) = 1, b'(T) = 0): the no-lurch lock-up, at which the engine is already
accelerating with the vehicle (w_e_ref'(T) = w_c_ref'(T) = a_c), so the acceleration continues
through the lock-up instead of dipping. A tracking error can leave the slip hanging just above
zero at T (the slip approaches zero asymptotically and the clutch never locks): after T the slip
reference therefore goes slowly negative (rate k_push = lockup_push_rad_s2, down to
-s_push = -lockup_push_max_rad_s), which makes the slip cross zero at a small rate.

While the driver is still releasing the brake (a hill start) the clutch start waits: the
clutch-speed reference stays at w_c0, so the MPC does not wind the clutch torque up against the
brake; it only keeps (14), w_c >= 0, which pre-loads the clutch against the grade (hill hold).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_sim._checks import require_finite, require_non_negative, require_positive
from firmware_sim.tcu.io import FaultCode, TcuInputs, TcuState
from firmware_sim.tcu.mpc import MpcPhase
from firmware_sim.tcu.params import TcuParams

__all__ = [
    "InputCheck",
    "LaunchPlan",
    "Supervisor",
    "SupervisorInputs",
    "SupervisorOutputs",
    "check_inputs",
    "launch_speed_rad_s",
    "engagement_time_s",
    "plan_launch",
    "ramp_towards",
    "smoothstep",
]

FloatArray = NDArray[np.float64]

#: States in which the MPC runs, and with which weights.
MPC_PHASE: dict[TcuState, MpcPhase] = {
    TcuState.LAUNCH: MpcPhase.SLIP,
    TcuState.LOCKUP: MpcPhase.LOCKUP,
}


def smoothstep(s: ArrayLike) -> FloatArray:
    """3 s^2 - 2 s^3 on s clipped to [0, 1]: 0 -> 1 with zero slope at both ends."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _smoothstep_slope(s: ArrayLike) -> FloatArray:
    """d smoothstep / ds (zero outside [0, 1])."""
    s = np.asarray(s, dtype=np.float64)
    inside = (s > 0.0) & (s < 1.0)
    return np.where(inside, 6.0 * s * (1.0 - s), 0.0)


def ramp_towards(value: float, target: float, max_step: float) -> float:
    """value moved towards target by at most max_step (>= 0)."""
    if max_step < 0.0 or not math.isfinite(max_step):
        raise ValueError(f"max_step must be finite and >= 0, got {max_step!r}")
    return value + min(max(target - value, -max_step), max_step)


def launch_speed_rad_s(params: TcuParams, pedal_pct: float) -> float:
    """Engine launch speed w_L for a pedal position: linear from the min (0 %) to the max (100 %)."""
    f = min(max(pedal_pct, 0.0), 100.0) / 100.0
    return params.launch_speed_min_rad_s + f * (
        params.launch_speed_max_rad_s - params.launch_speed_min_rad_s
    )


def engagement_time_s(params: TcuParams, pedal_pct: float) -> float:
    """Planned engagement time T (launch start to lock-up): from the max (0 %) to the min (100 %)."""
    f = min(max(pedal_pct, 0.0), 100.0) / 100.0
    return params.engagement_time_max_s - f * (
        params.engagement_time_max_s - params.engagement_time_min_s
    )


@dataclass(frozen=True)
class LaunchPlan:
    """The engine- and clutch-speed references of one launch (see the module docstring).

    start_time_s: launch start [s] (TCU time); clutch_start_time_s: start of the clutch-speed
    reference (brake released) [s], inf while it has not started; engine_speed_start_rad_s,
    clutch_speed_start_rad_s: w_e0, w_c0; launch_speed_rad_s: w_L; engagement_time_s: T (from
    the clutch start); engine_rise_time_s: T_rise; clutch_jerk_time_s: tau; slip_close_time_s:
    L; push_rate_rad_s2, push_max_rad_s: k_push, s_push (after T); min_slip_rad_s: the launch
    speed is at least w_c0 + min_slip_rad_s (a rolling start still gets a positive slip).
    """

    start_time_s: float
    clutch_start_time_s: float
    engine_speed_start_rad_s: float
    clutch_speed_start_rad_s: float
    launch_speed_rad_s: float
    engagement_time_s: float
    engine_rise_time_s: float
    clutch_jerk_time_s: float
    slip_close_time_s: float
    push_rate_rad_s2: float = 0.0
    push_max_rad_s: float = 0.0
    min_slip_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "start_time_s",
            "engine_speed_start_rad_s",
            "clutch_speed_start_rad_s",
            "launch_speed_rad_s",
        ):
            require_finite(f"LaunchPlan.{name}", getattr(self, name))
        if math.isnan(self.clutch_start_time_s) or self.clutch_start_time_s < self.start_time_s:
            raise ValueError(
                f"LaunchPlan.clutch_start_time_s={self.clutch_start_time_s!r}: must be >= "
                f"start_time_s={self.start_time_s!r} (inf: not started)"
            )
        for name in ("engagement_time_s", "engine_rise_time_s", "clutch_jerk_time_s"):
            require_positive(f"LaunchPlan.{name}", getattr(self, name))
        for name in ("push_rate_rad_s2", "push_max_rad_s", "min_slip_rad_s"):
            require_non_negative(f"LaunchPlan.{name}", getattr(self, name))
        if not 0.0 < self.slip_close_time_s < self.engagement_time_s:
            raise ValueError(
                f"LaunchPlan.slip_close_time_s={self.slip_close_time_s!r}: must lie in "
                f"(0, engagement_time_s={self.engagement_time_s!r})"
            )
        if not self.clutch_jerk_time_s < 2.0 * self.engagement_time_s:
            raise ValueError(
                f"LaunchPlan.clutch_jerk_time_s={self.clutch_jerk_time_s!r}: must be below "
                f"2 engagement_time_s={2.0 * self.engagement_time_s!r}"
            )

    @property
    def clutch_started(self) -> bool:
        return math.isfinite(self.clutch_start_time_s)

    @property
    def clutch_accel_rad_s2(self) -> float:
        """a_c = (w_L - w_c0) / (T - tau / 2), at least 0: the clutch-speed reference's slope."""
        span = self.engagement_time_s - 0.5 * self.clutch_jerk_time_s
        return max(self.launch_speed_rad_s - self.clutch_speed_start_rad_s, 0.0) / span

    @property
    def lockup_time_s(self) -> float:
        """Planned lock-up instant [s] (TCU time; inf before the clutch start)."""
        return self.clutch_start_time_s + self.engagement_time_s

    def _terms(self, time_s: ArrayLike, rates: bool) -> dict[str, FloatArray]:
        """w_e, w_c (and, with rates, their time derivatives) at TCU times time_s."""
        t_abs = np.asarray(time_s, dtype=np.float64)
        t = np.maximum(t_abs - self.start_time_s, 0.0)
        if self.clutch_started:
            t_c = np.maximum(t_abs - self.clutch_start_time_s, 0.0)
        else:
            t_c = np.zeros_like(t)
        tau, big_t, close = self.clutch_jerk_time_s, self.engagement_time_s, self.slip_close_time_s
        a_c = self.clutch_accel_rad_s2 if self.clutch_started else 0.0
        w_c = self.clutch_speed_start_rad_s + a_c * np.where(
            t_c < tau, t_c * t_c / (2.0 * tau), t_c - 0.5 * tau
        )
        w0, w_l, rise = (
            self.engine_speed_start_rad_s,
            self.launch_speed_rad_s,
            self.engine_rise_time_s,
        )
        w_hold = w0 + (w_l - w0) * smoothstep(t / rise)
        s_b = (t_c - (big_t - close)) / close
        b = smoothstep(s_b)
        after = t_c > big_t
        push = np.minimum(self.push_rate_rad_s2 * (t_c - big_t), self.push_max_rad_s)
        out = {"w_e": np.where(after, w_c - push, (1.0 - b) * w_hold + b * w_c), "w_c": w_c}
        if rates:
            dw_c = a_c * np.minimum(t_c / tau, 1.0)
            dw_hold = (w_l - w0) * _smoothstep_slope(t / rise) / rise
            db = _smoothstep_slope(s_b) / close
            dpush = np.where(push < self.push_max_rad_s, self.push_rate_rad_s2, 0.0)
            out["dw_c"] = dw_c
            out["dw_e"] = np.where(
                after, dw_c - dpush, (1.0 - b) * dw_hold + b * dw_c + db * (w_c - w_hold)
            )
        return out

    def references(self, time_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(w_e_ref, w_c_ref) [rad/s] at TCU times time_s (vectorised); both >= 0."""
        terms = self._terms(time_s, rates=False)
        return np.maximum(terms["w_e"], 0.0), np.maximum(terms["w_c"], 0.0)

    def slip_reference(self, time_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(slip_ref, d slip_ref / dt) [rad/s, rad/s^2] at TCU times time_s (vectorised).

        Both reach zero at the planned lock-up instant: the no-lurch condition.
        """
        terms = self._terms(time_s, rates=True)
        return terms["w_e"] - terms["w_c"], terms["dw_e"] - terms["dw_c"]

    def with_clutch_start(self, time_s: float, clutch_speed_rad_s: float) -> LaunchPlan:
        """The plan with the clutch-speed reference starting at time_s from that speed."""
        w_c0 = max(clutch_speed_rad_s, 0.0)
        return replace(
            self,
            clutch_start_time_s=time_s,
            clutch_speed_start_rad_s=w_c0,
            launch_speed_rad_s=max(self.launch_speed_rad_s, w_c0 + self.min_slip_rad_s),
        )


def plan_launch(
    params: TcuParams,
    start_time_s: float,
    pedal_pct: float,
    engine_speed_rad_s: float,
    clutch_speed_rad_s: float,
    clutch_start_time_s: float | None = None,
) -> LaunchPlan:
    """The launch plan for a pedal position from the speeds at the launch start (pure).

    clutch_start_time_s: when the clutch-speed reference starts (None: not yet, the brake is
    still being released).
    """
    for name, v in (
        ("start_time_s", start_time_s),
        ("pedal_pct", pedal_pct),
        ("engine_speed_rad_s", engine_speed_rad_s),
        ("clutch_speed_rad_s", clutch_speed_rad_s),
    ):
        require_finite(f"plan_launch: {name}", v)
    w_c0 = max(clutch_speed_rad_s, 0.0)
    return LaunchPlan(
        start_time_s=start_time_s,
        clutch_start_time_s=math.inf if clutch_start_time_s is None else clutch_start_time_s,
        engine_speed_start_rad_s=max(engine_speed_rad_s, 0.0),
        clutch_speed_start_rad_s=w_c0,
        launch_speed_rad_s=max(
            launch_speed_rad_s(params, pedal_pct), w_c0 + params.launch_min_slip_rad_s
        ),
        engagement_time_s=engagement_time_s(params, pedal_pct),
        engine_rise_time_s=params.engine_rise_time_s,
        clutch_jerk_time_s=params.clutch_jerk_time_s,
        slip_close_time_s=params.slip_close_time_s,
        push_rate_rad_s2=params.lockup_push_rad_s2,
        push_max_rad_s=params.lockup_push_max_rad_s,
        min_slip_rad_s=params.launch_min_slip_rad_s,
    )


# ---------------------------------------------------------------------------------------------
# Input checks (FAULT)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InputCheck:
    """Which needed inputs are missing: the timeout flags of TCU_Diag and the fault code."""

    fault: FaultCode
    ecu_timeout: bool
    plant_timeout: bool
    driver_timeout: bool
    rejected: bool
    """A valid-flagged input carries a non-finite value."""
    ecu_rejected: bool = False
    """The ECU frame is valid but carries a non-finite value."""

    @property
    def ok(self) -> bool:
        return self.fault is FaultCode.NONE

    @property
    def ecu_ok(self) -> bool:
        """The ECU's torque and speed are usable (the estimator may run)."""
        return not self.ecu_timeout and not self.ecu_rejected


_ECU_FIELDS = ("engine_torque_nm", "engine_speed_rad_s", "driver_torque_demand_nm")
_DRIVELINE_FIELDS = ("clutch_speed_rad_s", "wheel_speed_rad_s", "throwout_pos_mm")
_VEHICLE_FIELDS = ("vehicle_speed_m_s", "load_torque_nm", "road_slope_rad")
_DRIVER_FIELDS = ("accel_pedal_pct", "brake_pedal_pct")


def _finite(inputs: TcuInputs, names: tuple[str, ...]) -> bool:
    try:
        return all(math.isfinite(getattr(inputs, name)) for name in names)
    except TypeError:  # not a number
        return False


def check_inputs(inputs: TcuInputs) -> InputCheck:
    """Classify the inputs: all four frames (ECU, driveline, vehicle, driver) are needed.

    A timed-out frame (`*_valid` False) sets its timeout flag; a valid frame with a non-finite
    value is INPUT_REJECTED. The fault code is the most severe one (lowest non-zero value).
    """
    ecu_to = not inputs.ecu_valid
    plant_to = not (inputs.driveline_valid and inputs.vehicle_valid)
    driver_to = not inputs.driver_valid
    ecu_bad = inputs.ecu_valid and not _finite(inputs, _ECU_FIELDS)
    rejected = (
        ecu_bad
        or (inputs.driveline_valid and not _finite(inputs, _DRIVELINE_FIELDS))
        or (inputs.vehicle_valid and not _finite(inputs, _VEHICLE_FIELDS))
        or (inputs.driver_valid and not _finite(inputs, _DRIVER_FIELDS))
    )
    if ecu_to:
        fault = FaultCode.ECU_TIMEOUT
    elif plant_to:
        fault = FaultCode.PLANT_TIMEOUT
    elif driver_to:
        fault = FaultCode.DRIVER_TIMEOUT
    elif rejected:
        fault = FaultCode.INPUT_REJECTED
    else:
        fault = FaultCode.NONE
    return InputCheck(
        fault=fault,
        ecu_timeout=ecu_to,
        plant_timeout=plant_to,
        driver_timeout=driver_to,
        rejected=rejected,
        ecu_rejected=ecu_bad,
    )


# ---------------------------------------------------------------------------------------------
# The state machine
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SupervisorInputs:
    """What the supervisor looks at in one step (prepared by `TcuApp` from `TcuInputs`).

    time_s: TCU time [s]; engine_speed_rad_s: the (filtered) engine speed; clutch_speed_rad_s,
    slip_rad_s (w_e - w_c as measured), pedals and the launch request as received;
    throwout_pos_mm: measured bearing position; inputs: the `check_inputs` result;
    qp_fallback: the MPC's previous solve fell back.
    """

    time_s: float
    engine_speed_rad_s: float
    clutch_speed_rad_s: float
    slip_rad_s: float
    accel_pedal_pct: float
    brake_pedal_pct: float
    launch_request: bool
    throwout_pos_mm: float
    inputs: InputCheck
    qp_fallback: bool = False


@dataclass(frozen=True)
class SupervisorOutputs:
    """The state for this step and what goes with it.

    entered: the state changed in this step (from previous_state). phase: the MPC weights to
    use, None when the MPC does not run. plan: the launch plan (LAUNCH and LOCKUP, else None).
    fault: the active fault code; stall_risk: the engine speed fell below
    stall_risk_speed_rad_s during an engagement (the clutch is being opened).
    """

    state: TcuState
    previous_state: TcuState
    phase: MpcPhase | None
    plan: LaunchPlan | None
    fault: FaultCode
    stall_risk: bool
    time_in_state_s: float

    @property
    def entered(self) -> bool:
        return self.state is not self.previous_state


class Supervisor:
    """The launch state machine (see the module docstring). One `step` per 10 ms."""

    def __init__(self, params: TcuParams) -> None:
        if not isinstance(params, TcuParams):
            raise ValueError(f"params must be a TcuParams, got {params!r}")
        self.params = params
        self._state = TcuState.IDLE
        self._entered_s = 0.0
        self._plan: LaunchPlan | None = None
        self._pedal_max = 0.0
        self._pedal_seen = False
        self._brake_released = False
        self._slip_opened = False
        self._slips: deque[float] = deque(maxlen=params.lock_detect_steps)
        self._valid_count = 0
        self._qp_fallbacks = 0
        self._fault = FaultCode.NONE

    @property
    def state(self) -> TcuState:
        return self._state

    @property
    def plan(self) -> LaunchPlan | None:
        return self._plan

    def _go(self, state: TcuState, time_s: float) -> None:
        if state is not self._state:
            self._state = state
            self._entered_s = time_s
            self._slips.clear()
            if state not in MPC_PHASE:
                self._plan = None

    def _start_launch(self, inp: SupervisorInputs) -> None:
        p = self.params
        self._pedal_max = inp.accel_pedal_pct
        self._pedal_seen = inp.accel_pedal_pct >= p.launch_pedal_min_pct
        self._brake_released = inp.brake_pedal_pct <= p.brake_abort_pct
        self._slip_opened = inp.slip_rad_s >= p.lockup_entry_slip_rad_s
        released = inp.brake_pedal_pct <= p.launch_brake_release_pct
        self._plan = plan_launch(
            p,
            inp.time_s,
            inp.accel_pedal_pct,
            inp.engine_speed_rad_s,
            inp.clutch_speed_rad_s,
            clutch_start_time_s=inp.time_s if released else None,
        )
        self._go(TcuState.LAUNCH, inp.time_s)

    def _launch_aborted(self, inp: SupervisorInputs) -> bool:
        """Pedal released (after pressed), brake pressed (after released) or request dropped."""
        p = self.params
        if not inp.launch_request:
            return True
        if inp.accel_pedal_pct >= p.launch_pedal_min_pct:
            self._pedal_seen = True
        elif self._pedal_seen:
            return True
        if inp.brake_pedal_pct <= p.brake_abort_pct:
            self._brake_released = True
        elif self._brake_released:
            return True
        return False

    def _follow_pedal(self, inp: SupervisorInputs) -> None:
        """Re-plan for a pedal still moving (for plan_freeze_s after the launch start) and
        start the clutch-speed reference once the brake is released."""
        plan = self._plan
        if plan is None:
            return
        p = self.params
        if inp.time_s - plan.start_time_s <= p.plan_freeze_s and (
            inp.accel_pedal_pct > self._pedal_max
        ):
            self._pedal_max = inp.accel_pedal_pct
            plan = plan_launch(
                p,
                plan.start_time_s,
                self._pedal_max,
                plan.engine_speed_start_rad_s,
                plan.clutch_speed_start_rad_s,
                clutch_start_time_s=plan.clutch_start_time_s if plan.clutch_started else None,
            )
        if not plan.clutch_started and inp.brake_pedal_pct <= p.launch_brake_release_pct:
            plan = plan.with_clutch_start(inp.time_s, inp.clutch_speed_rad_s)
        self._plan = plan

    def _locked(self, slip_rad_s: float) -> bool:
        """Locked: the last lock_detect_steps slips are all small and small on average."""
        p = self.params
        self._slips.append(slip_rad_s)
        if len(self._slips) < p.lock_detect_steps:
            return False
        slips = np.fromiter(self._slips, float, len(self._slips))
        return bool(
            np.max(np.abs(slips)) < p.lock_slip_tol_rad_s
            and abs(float(np.mean(slips))) < p.lock_slip_mean_tol_rad_s
        )

    def step(self, inp: SupervisorInputs) -> SupervisorOutputs:
        """Advance the state machine by one step."""
        p = self.params
        previous = self._state
        t = inp.time_s
        stall_risk = False

        # Faults first: they win over everything.
        self._qp_fallbacks = self._qp_fallbacks + 1 if inp.qp_fallback else 0
        fault = inp.inputs.fault
        if fault is FaultCode.NONE and self._qp_fallbacks >= p.qp_fault_steps:
            fault = FaultCode.QP_FAILURE
        if fault is not FaultCode.NONE:
            self._fault = fault
            self._valid_count = 0
            self._qp_fallbacks = 0
            self._go(TcuState.FAULT, t)
        elif self._state is TcuState.FAULT:
            self._valid_count += 1
            if self._valid_count >= p.fault_recover_steps:
                self._fault = FaultCode.NONE
                self._go(TcuState.IDLE, t)
        else:
            self._fault = FaultCode.NONE

        state = self._state
        engaging = state in (TcuState.LAUNCH, TcuState.LOCKUP, TcuState.ENGAGED)
        if engaging and inp.engine_speed_rad_s < p.stall_risk_speed_rad_s:
            stall_risk = True
            self._go(TcuState.OPENING, t)
        elif state is TcuState.IDLE:
            if inp.launch_request and inp.accel_pedal_pct >= p.launch_pedal_min_pct:
                self._start_launch(inp)
        elif state in (TcuState.LAUNCH, TcuState.LOCKUP):
            if self._launch_aborted(inp):
                self._go(TcuState.OPENING, t)
            else:
                self._follow_pedal(inp)
                plan = self._plan
                assert plan is not None
                if inp.slip_rad_s >= p.lockup_entry_slip_rad_s:
                    self._slip_opened = True
                if state is TcuState.LAUNCH and (
                    (self._slip_opened and inp.slip_rad_s < p.lockup_entry_slip_rad_s)
                    or t >= plan.lockup_time_s - p.lockup_lead_s
                ):
                    self._go(TcuState.LOCKUP, t)
                elif state is TcuState.LOCKUP:
                    if self._locked(inp.slip_rad_s) or t - self._entered_s >= p.lockup_timeout_s:
                        self._go(TcuState.ENGAGED, t)
        elif state is TcuState.ENGAGED:
            braking = (not inp.launch_request) and inp.brake_pedal_pct > p.engaged_open_brake_pct
            if braking or inp.engine_speed_rad_s < p.engaged_open_speed_rad_s:
                self._go(TcuState.OPENING, t)
        elif state is TcuState.OPENING:
            if inp.throwout_pos_mm <= p.open_done_mm:
                self._go(TcuState.IDLE, t)

        if stall_risk:
            out_fault = FaultCode.STALL_RISK
        elif self._state is TcuState.FAULT:
            out_fault = self._fault
        else:
            out_fault = FaultCode.NONE
        return SupervisorOutputs(
            state=self._state,
            previous_state=previous,
            phase=MPC_PHASE.get(self._state),
            plan=self._plan,
            fault=out_fault,
            stall_risk=stall_risk,
            time_in_state_s=t - self._entered_s,
        )
