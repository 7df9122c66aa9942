"""Launch supervisor: the TCU's state machine and the per-state rules.

Launch supervisor: the TCU's state machine, the launch references and the per-state rules.

States (`TcuState`, values of the DBC):

    LEARNING <--(standing, due)-- IDLE ---(launch request, pedal)---> LAUNCH ---(slip small / near plan end)---> LOCKUP
      ^                                  |  |                                        |
      |                  (abort, stall)  |  +------------------(abort, stall)--------+
      |                                  v                                           v
      +----(bearing open)----------- OPENING <---(braking / engine slow)----------- ENGAGED
                                                                 (locked for a few samples)
    any state --(an input invalid, QP failing, bearing not following)--> FAULT --(ok again)--> IDLE

- IDLE: clutch at standby just below the kiss-point estimate (before the first learning and
  while one is due: at the learning's start position), no torque request (the ECU holds idle).
- LEARNING: standing with the wheel held, the bearing probes the clutch
  (`firmware_sim.tcu.learning`); a launch request ends it and starts the launch; IDLE when done.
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
- FAULT: a needed input is invalid (timed out or not finite), the bearing does not follow the
  command (`firmware_sim.tcu.tracking`) or the MPC keeps failing: torque
  request released, clutch to the safe (open) position; IDLE after `fault_recover_steps` valid
  steps.

The references of LAUNCH and LOCKUP are `firmware_sim.tcu.references`, the input checks behind
FAULT `firmware_sim.tcu.input_check`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from firmware_sim._checks import require
from firmware_sim._frozen import quick_init
from firmware_sim.tcu.input_check import InputCheck
from firmware_sim.tcu.mpc_params import MpcPhase
from firmware_sim.tcu.params import TcuParams
from firmware_sim.tcu.references import LaunchPlan, plan_launch
from firmware_sim.values import FaultCode, TcuState

__all__ = ["MPC_PHASE", "Supervisor", "SupervisorInputs", "SupervisorOutputs"]

#: States in which the MPC runs, and with which weights.
MPC_PHASE: dict[TcuState, MpcPhase] = {
    TcuState.LAUNCH: MpcPhase.SLIP,
    TcuState.LOCKUP: MpcPhase.LOCKUP,
}


@quick_init
@dataclass(frozen=True)
class SupervisorInputs:
    """What the supervisor looks at in one step (prepared by `TcuApp` from `TcuInputs`).

    time_s: TCU time [s]; engine_speed_rad_s: the (filtered) engine speed; clutch_speed_rad_s,
    slip_rad_s (w_e - w_c as measured), pedals and the launch request as received;
    throwout_pos_mm: measured bearing position; inputs: the `check_inputs` result;
    qp_fallback: the MPC's previous solve fell back; tracking_fault: the bearing does not follow
    the command (`firmware_sim.tcu.tracking.TrackingMonitor`).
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
    tracking_fault: bool = False
    slip_measured: bool = True
    """The slip is of this step's speed frames, not bridged over a lost one by the TCU's
    models: only a measured slip enters LOCKUP early or counts towards lock-up."""
    road_slope_rad: float = 0.0
    """The road's slope as received (a hill start plans a longer engagement)."""
    learn_start: bool = False
    """IDLE: a standstill learning is due and may start (`firmware_sim.tcu.adaptation`)."""
    learning_done: bool = False
    """LEARNING: the learning ended in this step."""
    drag: bool = False
    """Drag at standstill (the clutch transmits torque below its kiss point): a DRAG fault."""


@quick_init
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
        require(isinstance(params, TcuParams), "params", params, "be a TcuParams")
        self.params = params
        self._state = TcuState.IDLE
        self._entered_s = 0.0
        self._plan: LaunchPlan | None = None
        self._pedal_max = 0.0
        self._slope_rad = 0.0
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
        self._slope_rad = inp.road_slope_rad
        self._plan = plan_launch(
            p,
            inp.time_s,
            inp.accel_pedal_pct,
            inp.engine_speed_rad_s,
            inp.clutch_speed_rad_s,
            clutch_start_time_s=inp.time_s if released else None,
            slope_rad=inp.road_slope_rad,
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
                slope_rad=self._slope_rad,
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
        """Advance the state machine by one step: faults first, then the state's own rule."""
        previous = self._state
        self._update_fault(inp)
        stall_risk = self._advance(inp)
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
            time_in_state_s=inp.time_s - self._entered_s,
        )

    def _update_fault(self, inp: SupervisorInputs) -> None:
        """Faults win over everything: enter FAULT, or count the valid steps out of it."""
        p = self.params
        self._qp_fallbacks = self._qp_fallbacks + 1 if inp.qp_fallback else 0
        fault = inp.inputs.fault
        if fault is FaultCode.NONE and inp.tracking_fault:
            fault = FaultCode.ACTUATOR_TRACKING
        if fault is FaultCode.NONE and self._qp_fallbacks >= p.qp_fault_steps:
            fault = FaultCode.QP_FAILURE
        if fault is FaultCode.NONE and inp.drag:
            fault = FaultCode.DRAG
        if fault is not FaultCode.NONE:
            self._fault = fault
            self._valid_count = 0
            self._qp_fallbacks = 0
            self._go(TcuState.FAULT, inp.time_s)
        elif self._state is TcuState.FAULT:
            self._valid_count += 1
            if self._valid_count >= p.fault_recover_steps:
                self._fault = FaultCode.NONE
                self._go(TcuState.IDLE, inp.time_s)
        else:
            self._fault = FaultCode.NONE

    def _advance(self, inp: SupervisorInputs) -> bool:
        """The transition of the current state; True when it is the stall-risk opening."""
        state = self._state
        engaging = state in (TcuState.LAUNCH, TcuState.LOCKUP, TcuState.ENGAGED)
        if engaging and inp.engine_speed_rad_s < self.params.stall_risk_speed_rad_s:
            self._go(TcuState.OPENING, inp.time_s)
            return True
        if state is TcuState.IDLE:
            self._idle(inp)
        elif state in (TcuState.LAUNCH, TcuState.LOCKUP):
            self._slip_phase(inp)
        elif state is TcuState.ENGAGED:
            self._engaged(inp)
        elif state is TcuState.OPENING:
            self._opening(inp)
        elif state is TcuState.LEARNING:
            self._learning(inp)
        return False

    def _idle(self, inp: SupervisorInputs) -> None:
        if inp.launch_request and inp.accel_pedal_pct >= self.params.launch_pedal_min_pct:
            self._start_launch(inp)
        elif inp.learn_start:
            self._go(TcuState.LEARNING, inp.time_s)

    def _learning(self, inp: SupervisorInputs) -> None:
        """LEARNING -> LAUNCH on a launch request (the learning ends at once), -> IDLE when the
        learning is over."""
        if inp.launch_request and inp.accel_pedal_pct >= self.params.launch_pedal_min_pct:
            self._start_launch(inp)
        elif inp.learning_done:
            self._go(TcuState.IDLE, inp.time_s)

    def _slip_phase(self, inp: SupervisorInputs) -> None:
        """LAUNCH -> LOCKUP on a closing slip or near the plan's end; LOCKUP -> ENGAGED once
        locked or timed out; either -> OPENING on an abort."""
        p, t, state = self.params, inp.time_s, self._state
        if self._launch_aborted(inp):
            self._go(TcuState.OPENING, t)
            return
        self._follow_pedal(inp)
        plan = self._plan
        assert plan is not None
        if inp.slip_rad_s >= p.lockup_entry_slip_rad_s:
            self._slip_opened = True
        if state is TcuState.LAUNCH and (
            (self._slip_opened and inp.slip_measured and inp.slip_rad_s < p.lockup_entry_slip_rad_s)
            or t >= plan.lockup_time_s - p.lockup_lead_s
        ):
            self._go(TcuState.LOCKUP, t)
        elif state is TcuState.LOCKUP:
            locked = inp.slip_measured and self._locked(inp.slip_rad_s)
            if locked or t - self._entered_s >= p.lockup_timeout_s:
                self._go(TcuState.ENGAGED, t)

    def _engaged(self, inp: SupervisorInputs) -> None:
        """ENGAGED -> OPENING when the driver brakes to a stop or the engine slows down."""
        p = self.params
        braking = (not inp.launch_request) and inp.brake_pedal_pct > p.engaged_open_brake_pct
        if braking or inp.engine_speed_rad_s < p.engaged_open_speed_rad_s:
            self._go(TcuState.OPENING, inp.time_s)

    def _opening(self, inp: SupervisorInputs) -> None:
        if inp.throwout_pos_mm <= self.params.open_done_mm:
            self._go(TcuState.IDLE, inp.time_s)
