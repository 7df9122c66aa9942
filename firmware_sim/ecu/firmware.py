"""Engine ECU firmware: a pure 10 ms step function and a tiny stateful wrapper. No CAN here.

Per step (see ``EcuParams`` for the formulas):
1. driver demand from the pedal torque map at the measured engine speed;
2. arbitration with the TCU request: OVERRIDE replaces the demand, LIMIT caps it, an invalid
   (timed-out) request or NONE leaves the driver's demand;
3. idle-speed / anti-stall floor (PI on the engine speed): the command is max(demand, floor)
   whenever the floor is active - always without a request or with LIMIT (target: idle speed),
   and with OVERRIDE only below the anti-stall speed (target: anti-stall speed), so the floor
   protects the engine without fighting the TCU's MPC above that speed;
4. the rev limiter (`rev_limit`): a soft ceiling lowered at a bounded rate before the speed
   limit, the fuel cut as its backstop;
5. limits [-73, 320] Nm (10) and torque build-up: at most 20 Nm change per step (12) through a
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
    rev_ceiling_nm: float = math.inf
    """The rev limiter's torque ceiling (inf: not limiting)."""
    rev_cut: bool = False
    """The fuel cut is on."""
    last_speed_rad_s: float = math.nan
    accel_rad_s2: float = 0.0
    """The filtered engine acceleration (the rev limiter's)."""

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
    ``rev_limit_active``: the rev limiter lowered the command (its ceiling or the fuel cut).
    """

    engine_torque_actual_nm: float
    engine_speed_rad_s: float
    driver_torque_demand_nm: float
    idle_active: bool
    request_honoured: bool
    torque_command_nm: float = 0.0
    speed_valid: bool = True
    rev_limit_active: bool = False


_REV_GAIN = 0.2  # above the limit the ceiling falls by this many minimum rates per rad/s
_REV_BAND_RAD_S = 20.0  # below the limit the ceiling's rise slows down over this band


@quick_init
@dataclass(frozen=True)
class RevLimit:
    """The rev limiter's step: its new memory and the command it lets through."""

    ceiling_nm: float
    cut: bool
    last_speed_rad_s: float
    accel_rad_s2: float
    command_nm: float
    active: bool


def rev_limit(
    params: EcuParams, state: EcuState, speed_rad_s: float, command_nm: float
) -> RevLimit:
    """The rev limiter of `EcuParams` on this step's command. With the engine accelerating at
    a and the torque T let through, a ceiling falling at rate R stops the rise after
    a T / (2 R) more, so R = a T / (2 (w_lim - w)) is the gentlest rate that ends at the
    limit: the ceiling falls at it (at most rev_torque_rate_max_nm_s, the most above the
    limit, or no limit for a free engine: T / a below rev_free_inertia_kg_m2) once it reaches
    rev_torque_rate_min_nm_s, from rev_soft_start_rad_s on, is held
    while R is between half that and it, and rises back at the minimum rate below (slower
    within _REV_BAND_RAD_S of the limit); above the limit it falls by _REV_GAIN minimum rates
    per rad/s over it besides; the fuel cut (the map's closed-throttle torque) from
    rev_cut_rad_s down to its hysteresis."""
    p, w = params, speed_rad_s
    last = state.last_speed_rad_s
    dw = (w - last) / p.dt_s if math.isfinite(last) else 0.0
    accel = state.accel_rad_s2 + p.rev_accel_filter * (dw - state.accel_rad_s2)
    through = min(state.rev_ceiling_nm, command_nm)
    # the rate that ends the rise at the limit (within 1 rad/s of it: as at 1 rad/s)
    need = max(accel, 0.0) * max(through, 0.0) / (2.0 * max(p.rev_limit_rad_s - w, 1.0))
    r_min, r_max = p.rev_torque_rate_min_nm_s, p.rev_torque_rate_max_nm_s
    if accel > 0.0 and through < p.rev_free_inertia_kg_m2 * accel:
        r_max = math.inf  # T / a below a driven car's inertia: a free engine, no jerk to bound
    over = w - p.rev_limit_rad_s
    armed = w >= p.rev_soft_start_rad_s
    if armed and (need >= r_min or over > 0.0):  # above: also in proportion to the excess
        fall = min(need if need >= r_min else 0.0, r_max) + _REV_GAIN * r_min * max(over, 0.0)
        ceiling = max(through - min(fall, r_max) * p.dt_s, 0.0)
    elif armed and need >= 0.5 * r_min:  # held: neither falling nor rising
        ceiling = through
    else:  # rising, slower the nearer the limit
        rise = (
            r_min * p.dt_s * min(max(-over / _REV_BAND_RAD_S, 0.0), 1.0)
            if armed
            else r_min * p.dt_s
        )
        ceiling = state.rev_ceiling_nm + rise
        ceiling = ceiling if ceiling < p.torque_max_nm else math.inf
    off = p.rev_cut_rad_s - p.rev_cut_hysteresis_rad_s
    cut = w >= p.rev_cut_rad_s or (state.rev_cut and w > off)
    limited = min(command_nm, ceiling)
    if cut:
        limited = min(limited, driver_demand_nm(p, 0.0, w))
    return RevLimit(ceiling, cut, w, accel, limited, limited < command_nm)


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
    rev = rev_limit(params, state, w, unclipped) if inputs.speed_valid else None
    if rev is not None:
        unclipped = rev.command_nm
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

    limiting = rev is not None and rev.active
    honoured = (
        mode is not TorqueRequestMode.NONE
        and not idle_active
        and not limiting
        and command == unclipped
    )
    new_state = EcuState(actual, integ)
    if rev is not None:
        new_state = EcuState(
            actual, integ, rev.ceiling_nm, rev.cut, rev.last_speed_rad_s, rev.accel_rad_s2
        )
    return new_state, EcuOutputs(
        engine_torque_actual_nm=actual,
        engine_speed_rad_s=w,
        driver_torque_demand_nm=driver,
        idle_active=idle_active,
        request_honoured=honoured,
        torque_command_nm=command,
        speed_valid=inputs.speed_valid,
        rev_limit_active=limiting,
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
