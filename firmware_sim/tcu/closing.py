"""ENGAGED: the clutch closed on a ramp, softly while a slip may remain."""

from __future__ import annotations

from firmware_sim.tcu.clutch_map import (
    ClutchMapParams,
    clutch_torque_scalar_nm,
    throwout_for_torque_scalar_mm,
)
from firmware_sim.tcu.params import TcuParams
from firmware_sim.tcu.references import ramp_towards

__all__ = ["close_command_mm"]


def close_command_mm(
    x_cmd_mm: float,
    engaged_steps: int,
    kiss_mm: float,
    friction_scale: float,
    clutch: ClutchMapParams,
    p: TcuParams,
) -> float:
    """The bearing command of an ENGAGED step: towards `closed_position_mm` at `close_rate_mm_s`;
    for the first `engage_soft_steps` the clutch's capacity (1)-(3) at zero slip rises by at
    most `clutch_torque_lockup_step_nm` per step. The TCU's lock detection (a mean of measured
    slips) can come with a small slip left, and a faster rise then snaps the clutch shut: the
    torque step of the snap is a jerk (at 4 mm/s near lock-up about 5 Nm per step)."""
    target = ramp_towards(x_cmd_mm, p.closed_position_mm, p.close_rate_mm_s * p.dt_s)
    if engaged_steps >= p.engage_soft_steps or target <= x_cmd_mm or x_cmd_mm <= kiss_mm:
        return target
    capacity = clutch_torque_scalar_nm(x_cmd_mm, kiss_mm, 0.0, clutch, friction_scale)
    soft = throwout_for_torque_scalar_mm(
        capacity + p.clutch_torque_lockup_step_nm, kiss_mm, 0.0, clutch, p.standby_gap_mm,
        friction_scale,
    )  # fmt: skip
    return min(target, max(soft, x_cmd_mm))
