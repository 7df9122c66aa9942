"""Engine ECU firmware: a pure 10 ms step function and a tiny stateful wrapper. No CAN here.

Per step (see ``EcuParams`` for the formulas):
1. driver demand from the pedal torque map at the measured engine speed;
2. arbitration with the TCU request: OVERRIDE replaces the demand, LIMIT caps it, an invalid
   (timed-out) request or NONE leaves the driver's demand;
3. idle-speed / anti-stall floor (PI on the engine speed): the command is max(demand, floor)
   whenever the floor is active - always without a request or with LIMIT (target: idle speed),
   and with OVERRIDE only below the anti-stall speed (target: anti-stall speed), so the floor
   protects the engine without fighting the TCU's MPC above that speed;
4. limits [-73, 320] Nm (10) and torque build-up: at most 20 Nm change per step (12) through a
   first-order lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_sim._checks import is_finite_number, require, require_finite
from firmware_sim._frozen import quick_init
from firmware_sim.ecu.params import EcuParams
from firmware_sim.ecu.torque_map import interpolate_map
from firmware_sim.values import TorqueRequestMode

_MODES = frozenset(TorqueRequestMode)
_MODES_RULE = f"be one of {[m.name for m in TorqueRequestMode]}"


@quick_init
@dataclass(frozen=True)
class EcuInputs:
    """What the ECU reads each step.

    ``request_valid`` False means the TCU's request timed out (or was rejected); the ECU then
    ignores ``torque_request_nm`` and ``request_mode``.
    """

    engine_speed_rad_s: float
    accel_pedal_pct: float
    torque_request_nm: float = 0.0
    request_mode: TorqueRequestMode = TorqueRequestMode.NONE
    request_valid: bool = False
    speed_valid: bool = True
    """False when the crank speed sensor is lost: no idle control (it would wind up on a stale
    speed), no TCU request, only the idle feed-forward torque (limp home); reported as
    ``EcuOutputs.speed_valid`` so the TCU knows the engine speed is not usable."""

    def __post_init__(self) -> None:
        require_finite("EcuInputs.engine_speed_rad_s", self.engine_speed_rad_s)
        pedal = self.accel_pedal_pct
        require(
            is_finite_number(pedal) and 0.0 <= pedal <= 100.0,
            "EcuInputs.accel_pedal_pct",
            pedal,
            "be in [0, 100]",
        )
        valid = self.request_mode in _MODES
        require(valid, "EcuInputs.request_mode", self.request_mode, _MODES_RULE)
        object.__setattr__(self, "request_mode", TorqueRequestMode(self.request_mode))
        if self.request_valid:
            require_finite("EcuInputs.torque_request_nm (a valid request)", self.torque_request_nm)


@quick_init
@dataclass(frozen=True)
class EcuState:
    """The ECU's memory: actual (built-up) torque and the idle controller's integrator."""

    torque_actual_nm: float
    idle_integrator_nm: float = 0.0

    @classmethod
    def initial(cls, params: EcuParams) -> EcuState:
        return cls(torque_actual_nm=params.initial_torque_nm, idle_integrator_nm=0.0)


@quick_init
@dataclass(frozen=True)
class EcuOutputs:
    """What the ECU reports each step (ECU_EngineStatus).

    ``idle_active``: the idle/anti-stall floor set the command this step.
    ``request_honoured``: a valid TCU request (OVERRIDE or LIMIT) was applied to the command
    unchanged - not raised by the floor and within the torque limits. The actual torque then
    follows the command through the build-up (rate limit and lag).
    """

    engine_torque_actual_nm: float
    engine_speed_rad_s: float
    driver_torque_demand_nm: float
    idle_active: bool
    request_honoured: bool
    torque_command_nm: float = 0.0
    speed_valid: bool = True


def driver_demand_nm(params: EcuParams, accel_pedal_pct: float, engine_speed_rad_s: float) -> float:
    """Driver demand torque from the pedal map [Nm]."""
    return interpolate_map(
        params.pedal_breakpoints_pct,
        params.speed_breakpoints_rad_s,
        params.torque_map_nm,
        accel_pedal_pct,
        max(engine_speed_rad_s, 0.0),
    )


def ecu_step(params: EcuParams, state: EcuState, inputs: EcuInputs) -> tuple[EcuState, EcuOutputs]:
    """One 10 ms ECU step. Pure: returns the new state and the outputs."""
    w = inputs.engine_speed_rad_s
    driver = driver_demand_nm(params, inputs.accel_pedal_pct, w)
    mode = inputs.request_mode if inputs.request_valid else TorqueRequestMode.NONE
    if not inputs.speed_valid:  # limp home: no closed loop on a speed we do not have
        mode = TorqueRequestMode.NONE
        demand = params.idle_torque_ff_nm
        target = params.idle_speed_rad_s
        floor_enabled = False
    elif mode is TorqueRequestMode.OVERRIDE:
        demand = inputs.torque_request_nm
        target = params.anti_stall_speed_rad_s
        floor_enabled = w < target
    elif mode is TorqueRequestMode.LIMIT:
        demand = min(driver, inputs.torque_request_nm)
        target = params.idle_speed_rad_s
        floor_enabled = True
    else:
        demand = driver
        target = params.idle_speed_rad_s
        floor_enabled = True

    error = target - w
    integ = state.idle_integrator_nm
    floor = params.idle_torque_ff_nm + params.idle_kp_nm_s_rad * error + integ
    idle_active = floor_enabled and floor > demand
    unclipped = floor if idle_active else demand
    command = min(max(unclipped, params.torque_min_nm), params.torque_max_nm)

    # integrator: conditional integration while the floor binds (no wind-up against the upper
    # torque limit), otherwise a leak towards zero
    if idle_active:
        saturated_up = command >= params.torque_max_nm and error > 0.0
        if not saturated_up:
            lim = params.idle_integrator_max_nm
            integ = min(max(integ + params.idle_ki_nm_rad * error * params.dt_s, -lim), lim)
    elif params.idle_leak_s > 0.0:
        integ *= math.exp(-params.dt_s / params.idle_leak_s)
    else:
        integ = 0.0

    # torque build-up: first-order lag whose per-step change is rate limited
    alpha = 1.0 if params.torque_lag_s == 0.0 else -math.expm1(-params.dt_s / params.torque_lag_s)
    rate = params.torque_rate_max_nm
    prev = state.torque_actual_nm
    delta = min(max(alpha * (command - prev), -rate), rate)
    actual = min(max(prev + delta, params.torque_min_nm), params.torque_max_nm)

    honoured = mode is not TorqueRequestMode.NONE and not idle_active and command == unclipped
    return EcuState(torque_actual_nm=actual, idle_integrator_nm=integ), EcuOutputs(
        engine_torque_actual_nm=actual,
        engine_speed_rad_s=w,
        driver_torque_demand_nm=driver,
        idle_active=idle_active,
        request_honoured=honoured,
        torque_command_nm=command,
        speed_valid=inputs.speed_valid,
    )


class EcuFirmware:
    """Stateful wrapper for the ECU node: ``EcuFirmware(params).step(inputs) -> EcuOutputs``."""

    def __init__(self, params: EcuParams | None = None) -> None:
        self.params = params if params is not None else EcuParams()
        self.state = EcuState.initial(self.params)

    def reset(self) -> None:
        self.state = EcuState.initial(self.params)

    def step(self, inputs: EcuInputs) -> EcuOutputs:
        self.state, outputs = ecu_step(self.params, self.state, inputs)
        return outputs
