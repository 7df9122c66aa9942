"""ENGAGED: the clutch closed on a ramp, its capacity rising at a bounded rate."""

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
    kiss_mm: float,
    friction_scale: float,
    clutch: ClutchMapParams,
    p: TcuParams,
    torque_step_nm: float,
) -> float:
    """The bearing command of an ENGAGED step: towards `closed_position_mm` at `close_rate_mm_s`,
    the clutch's capacity (1)-(3) at zero slip rising by at most torque_step_nm per step until
    the map's full capacity. The TCU's lock detection (a mean of measured slips) can come with
    a small slip left, and a faster rise then snaps the clutch shut: the torque step of the snap
    is a jerk (at 4 mm/s near lock-up about 5 Nm per step); locked, the capacity above the
    transmitted torque is felt nowhere."""
    target = ramp_towards(x_cmd_mm, p.closed_position_mm, p.close_rate_mm_s * p.dt_s)
    if target <= x_cmd_mm or x_cmd_mm <= kiss_mm or x_cmd_mm >= clutch.x_cls_mm:
        return target
    capacity = clutch_torque_scalar_nm(x_cmd_mm, kiss_mm, 0.0, clutch, friction_scale)
    soft = throwout_for_torque_scalar_mm(
        capacity + torque_step_nm, kiss_mm, 0.0, clutch, p.standby_gap_mm, friction_scale
    )
    return min(target, max(soft, x_cmd_mm))
