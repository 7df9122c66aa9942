"""Throw-out bearing actuator and the true kiss-point's drift between engagements."""

from __future__ import annotations

import math
from typing import Protocol

from hil.plant.params import ActuatorParams, ClutchParams


class ActuatorModel(Protocol):
    """What the plant steps as its throwout actuator: `ActuatorLag`, or a faulty actuator a
    fault injection puts in its place (`hil.faults.plant`)."""

    def step(self, position_mm: float, command_mm: float) -> float:
        """The bearing position [mm] one step later, from `position_mm` under `command_mm`."""
        ...


class ActuatorLag:
    """The actuator of ``params`` at the fixed step ``h`` [s], its constants computed once.

    First-order lag (time constant ``params.time_constant_s``, exact over the step for a held
    command) whose change per step is limited to ``rate_limit_mm_s * h``; the command and the
    position are clipped to the stroke [position_min_mm, position_max_mm].
    """

    __slots__ = ("lo", "hi", "alpha", "max_move")

    def __init__(self, params: ActuatorParams, h: float) -> None:
        self.lo, self.hi = params.position_min_mm, params.position_max_mm
        if params.time_constant_s > 0.0:
            self.alpha = -math.expm1(-h / params.time_constant_s)
        else:
            self.alpha = 1.0
        self.max_move = params.rate_limit_mm_s * h

    def step(self, position_mm: float, command_mm: float) -> float:
        """The bearing position one step later, moving towards ``command_mm``.

        The clips are written out: the same values as ``min(max(v, lo), hi)``, without the calls
        (this runs 1000 times per simulated second).
        """
        lo, hi, max_move = self.lo, self.hi, self.max_move
        cmd = lo if command_mm < lo else command_mm
        cmd = hi if hi < cmd else cmd
        move = self.alpha * (cmd - position_mm)
        move = -max_move if move < -max_move else move
        move = max_move if max_move < move else move
        x = position_mm + move
        x = lo if x < lo else x
        return hi if hi < x else x

    def written_out(self, command_mm: float) -> tuple[float, float, float, float, float, float]:
        """What `step` uses for a held ``command_mm``, for a caller that writes the step out:
        (lo, hi, alpha, -max_move, max_move, the clipped command)."""
        lo, hi = self.lo, self.hi
        cmd = lo if command_mm < lo else command_mm
        cmd = hi if hi < cmd else cmd
        return lo, hi, self.alpha, -self.max_move, self.max_move, cmd


def actuator_step(position_mm: float, command_mm: float, params: ActuatorParams, h: float) -> float:
    """Advance the bearing position by ``h`` seconds towards ``command_mm`` (see `ActuatorLag`)."""
    return ActuatorLag(params, h).step(position_mm, command_mm)


class KissPointTracker:
    """Counts engagements and applies the true kiss-point of each (see ``ClutchParams``).

    Engagement 0 starts with the run. The bearing "touches" when its true position exceeds the
    current kiss-point; a touched clutch that is fully opened again (true position <=
    ``open_threshold_mm``) starts the next engagement, whose kiss-point takes effect at once -
    while the clutch is open, so the transmitted torque is zero before and after the change.
    ``touched``: the bearing has touched in the current engagement (read-only outside).
    ``shift_mm`` (`shift`): a shift of the kiss point of the current and every later engagement
    (wear, a thermal shift: the ``kiss_shift`` fault), on top of ``kiss_point_for``.
    """

    def __init__(self, params: ClutchParams) -> None:
        self._params = params
        self.engagement = 0
        self.shift_mm = 0.0
        self.kiss_point_mm = params.kiss_point_for(0)
        self.touched = False

    def shift(self, delta_mm: float) -> None:
        """Move the true kiss point of this and every later engagement by `delta_mm` from
        ``kiss_point_for`` (0: none); at once, also in the middle of an engagement."""
        self.shift_mm = float(delta_mm)
        self.kiss_point_mm = self._kiss_point_of(self.engagement)

    def _kiss_point_of(self, engagement: int) -> float:
        x = self._params.kiss_point_for(engagement)
        if not self.shift_mm:
            return x
        shifted = x + self.shift_mm
        p = self._params
        if not p.open_threshold_mm < shifted < p.close_point_mm:
            raise ValueError(
                f"kiss_shift: delta_mm={self.shift_mm:g} moves the kiss point of engagement "
                f"{engagement} ({x:.4f} mm) to {shifted:.4f} mm, outside (open_threshold_mm="
                f"{p.open_threshold_mm:g}, close_point_mm={p.close_point_mm:g})"
            )
        return shifted

    def update(self, position_mm: float) -> None:
        if position_mm > self.kiss_point_mm:
            self.touched = True
        elif self.touched and position_mm <= self._params.open_threshold_mm:
            self.engagement += 1
            self.kiss_point_mm = self._kiss_point_of(self.engagement)
            self.touched = False
