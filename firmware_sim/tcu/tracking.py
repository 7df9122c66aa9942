"""Command-tracking monitor of the throwout actuator: does the bearing follow the TCU's command?

The TCU knows its own commands and the nominal actuator (a first-order lag with a rate limit,
`TcuParams.actuator`: time_constant_s, rate_limit_mm_s). From the commands it predicts
where the bearing should be and compares the measured position (PLANT_Driveline
ThrowoutPosMeas) with it. A measured position outside the band for longer than
`tracking_time_s` is an ACTUATOR_TRACKING fault: an actuator that is stuck, hijacked by another
command, or not receiving the TCU's commands (its limp home opening the clutch).

The band: the prediction of this step and of the previous one (the loop may apply a command one
step late, in a realtime run) widened by `tracking_tolerance_mm` on both sides.
"""

from __future__ import annotations

import math

from firmware_sim._checks import is_finite_number, require
from firmware_sim.tcu.params import TcuParams

__all__ = ["TrackingMonitor"]

#: Integration steps of the actuator model per TCU step (the plant's actuator runs at 1 ms).
SUBSTEPS = 10


class TrackingMonitor:
    """One `step` per TCU step; True while the tracking fault is active."""

    def __init__(self, params: TcuParams) -> None:
        require(isinstance(params, TcuParams), "params", params, "be a TcuParams")
        h = params.dt_s / SUBSTEPS
        tau = params.actuator.time_constant_s
        self._alpha = 1.0 if tau == 0.0 else -math.expm1(-h / tau)
        self._max_move = params.actuator.rate_limit_mm_s * h
        self._tol = params.tracking_tolerance_mm
        self._limit = max(1, math.ceil(params.tracking_time_s / params.dt_s - 1e-9))
        self._expected: float | None = None
        self._previous: float | None = None
        self._out_steps = 0
        self.error_mm = 0.0
        """Distance of the last valid measurement from the band (0 inside it)."""

    @property
    def fault(self) -> bool:
        return self._out_steps >= self._limit

    def _advance(self, x: float, command_mm: float) -> float:
        alpha, max_move = self._alpha, self._max_move
        for _ in range(SUBSTEPS):
            move = alpha * (command_mm - x)
            # min(max(move, -max_move), max_move), written out (the same value, NaN included)
            x += -max_move if move < -max_move else (max_move if move > max_move else move)
        return x

    def step(self, command_mm: float, measured_mm: float, measured_valid: bool) -> bool:
        """`command_mm`: the command the TCU sent in its previous step (what the actuator
        followed since); `measured_mm`: the bearing position measured now. An invalid or
        non-finite measurement leaves the count as it is (the input checks report it)."""
        ok = measured_valid and is_finite_number(measured_mm)
        if self._expected is None:
            if ok:  # the first valid measurement is where the bearing is
                self._expected = self._previous = float(measured_mm)
            return False
        if is_finite_number(command_mm):
            self._previous = self._expected
            self._expected = self._advance(self._expected, float(command_mm))
        if not ok:
            return self.fault
        previous = self._previous
        assert previous is not None  # set with the first expected position
        lo = min(self._expected, previous) - self._tol
        hi = max(self._expected, previous) + self._tol
        self.error_mm = max(lo - measured_mm, measured_mm - hi, 0.0)
        self._out_steps = self._out_steps + 1 if self.error_mm > 0.0 else 0
        return self.fault
