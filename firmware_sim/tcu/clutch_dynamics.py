"""Clutch-torque dynamics from the actuator: the known input of the clutch-torque estimator.

The TCU knows what it commands. The throwout bearing follows the command through the
actuator's lag (first order, time constant tau, rate limited; the nominal actuator as the TCU
knows it), and the clutch map (1)-(3) with the kiss-point the map inverse uses turns the bearing
positions into clutch torque. So the command history predicts how the clutch torque changes
from one 10 ms frame to the next - before the engine speed can show it. That change is the
known increment u_k of the estimator's FRAME_MEAN model (`firmware_sim.tcu.estimator`): only
the change, never the level, so a map that is off (a kiss-point not identified yet) shifts
nothing for good; the filter's speed measurement keeps the level and corrects the rest.

Per step: `observe(measured position)` before the step's command pulls the modelled position
at t_k towards the measured one by `position_gain` (so it cannot drift from the real bearing)
and returns it; `increment_nm(command, kiss-point, slip)` after the command runs the bearing
model over the next frame (`substeps` exact first-order steps, each rate limited; the torque of
a sub-step at its midpoint position) and returns the mean map torque of that frame minus the
mean of the frame before (both with this step's kiss-point and slip, so a new kiss-point
estimate is no step of the increment). With the slip below `slip_min_rad_s` the clutch is
locked or about to be, its torque is not the map's, and the increment is 0. Signed: the torque
opposes the slip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_sim._checks import (
    is_finite_number,
    require,
    require_positive,
    require_ranges,
    with_ranges,
)
from firmware_sim.tcu.clutch_map import ClutchMapParams, clutch_capacity_nm, clutch_torque_kernel

__all__ = ["ActuatorModelParams", "ClutchTorquePredictor"]


@with_ranges(
    {
        "time_constant_s": (0.0, 1.0),  # 0 = no lag
        "rate_limit_mm_s": (0.1, 10_000.0),
        "substeps": (1, 100),
        "position_gain": (0.0, 1.0),
        "slip_min_rad_s": (0.0, 100.0),
    }
)
@dataclass(frozen=True)
class ActuatorModelParams:
    """The TCU's nominal model of the throwout-bearing actuator and of its use.

    time_constant_s: first-order lag of the bearing behind its command (0: none).
    rate_limit_mm_s: largest bearing speed.
    substeps: sub-steps per frame of the bearing model and the mean torque.
    position_gain: share of the measured-minus-modelled position the model takes per step
        (0: pure model, 1: the measurement; small, the measurement is noisy).
    slip_min_rad_s: below this measured |slip| the increment is 0 (locked clutch).
    """

    time_constant_s: float = 0.020
    rate_limit_mm_s: float = 200.0
    substeps: int = 5
    position_gain: float = 0.05
    slip_min_rad_s: float = 3.0

    def __post_init__(self) -> None:
        require_ranges(self)


class ClutchTorquePredictor:
    """The frame-to-frame change of the clutch torque predicted from the clutch commands (see
    the module doc). No exception on the step's values: a non-finite one gives 0."""

    def __init__(self, params: ActuatorModelParams, clutch: ClutchMapParams, dt_s: float) -> None:
        require(
            isinstance(params, ActuatorModelParams), "params", params, "be an ActuatorModelParams"
        )
        require_positive("dt_s", dt_s)
        self.params = params
        self._clutch = clutch
        h = dt_s / params.substeps
        self._alpha = (
            1.0 if params.time_constant_s == 0.0 else -math.expm1(-h / params.time_constant_s)
        )
        self._max_move_mm = params.rate_limit_mm_s * h
        self._position_mm = math.nan  # modelled bearing position now (NaN: not started)
        self._last_frame_mm = [0.0] * params.substeps  # midpoints of the frame just ended
        self._capacity_gain = clutch.n_pairs * clutch.radius_m * clutch.force_max_n
        # numpy sums fewer than 8 elements in order: the scalar mean below is np.mean's
        self._scalar_mean = params.substeps < 8

    def reset(self) -> None:
        """Start again from the next measured position."""
        self._position_mm = math.nan

    @property
    def position_mm(self) -> float:
        """The modelled bearing position at the end of the predicted frame (NaN before)."""
        return self._position_mm

    def _frame(self, command_mm: float) -> list[float]:
        """Advance the model over one frame under the command; its sub-step midpoints."""
        x = self._position_mm
        alpha, max_move = self._alpha, self._max_move_mm
        mids = []
        for _ in range(self.params.substeps):
            move = alpha * (command_mm - x)
            # min(max(move, -max_move), max_move), written out (the same value, NaN included)
            move = -max_move if move < -max_move else (max_move if move > max_move else move)
            mids.append(x + 0.5 * move)
            x += move
        self._position_mm = x
        return mids

    def observe(self, measured_mm: float) -> float:
        """The modelled bearing position now, pulled towards the measured one (NaN before the
        first finite measurement)."""
        if not is_finite_number(measured_mm):
            return self._position_mm
        if math.isnan(self._position_mm):
            self._position_mm = measured_mm
            self._last_frame_mm = [measured_mm] * self.params.substeps
        else:
            self._position_mm += self.params.position_gain * (measured_mm - self._position_mm)
        return self._position_mm

    def increment_nm(
        self,
        command_mm: float,
        kisspoint_mm: float,
        slip_rad_s: float,
        friction_scale: float = 1.0,
    ) -> float:
        """The change of the mean clutch torque from the frame that just ended to the next one,
        under this step's command (signed with the slip; 0 below slip_min_rad_s; the map's
        friction scaled by friction_scale, as `clutch_map.friction_coefficient`)."""
        if not (
            is_finite_number(command_mm)
            and is_finite_number(kisspoint_mm)
            and is_finite_number(slip_rad_s)
        ):
            return 0.0
        if math.isnan(self._position_mm):
            self._position_mm = command_mm
            self._last_frame_mm = [command_mm] * self.params.substeps
        frame = self._frame(command_mm)
        last, self._last_frame_mm = self._last_frame_mm, frame
        p = self._clutch
        if abs(slip_rad_s) < self.params.slip_min_rad_s or not 0.0 <= kisspoint_mm < p.x_cls_mm:
            return 0.0
        if not self._scalar_mean:
            capacity = float(clutch_capacity_nm(abs(slip_rad_s), p, friction_scale))
            torque, _ = clutch_torque_kernel(np.r_[frame, last], kisspoint_mm, capacity, p.x_cls_mm)
            n = self.params.substeps
            change = float(np.mean(torque[:n]) - np.mean(torque[n:]))
        else:
            mu_s = p.mu * friction_scale
            mu = min(max(mu_s - p.beta_s_per_rad * abs(slip_rad_s), p.mu_sat_min), mu_s)
            capacity = self._capacity_gain * mu  # the frames' common capacity and span
            span = p.x_cls_mm - kisspoint_mm
            change = self._mean_torque(frame, kisspoint_mm, capacity, span) - self._mean_torque(
                last, kisspoint_mm, capacity, span
            )
        return change if slip_rad_s > 0.0 else -change

    @staticmethod
    def _mean_torque(
        positions: list[float], kisspoint_mm: float, capacity: float, span: float
    ) -> float:
        """The mean map torque (1)-(3) over the positions (capacity n R mu F, span x_cls - c),
        in scalar arithmetic that gives what `clutch_torque_kernel` and np.mean give (same
        operations, same order; min/max as comparisons, NaN kept)."""
        total = 0.0
        for i, x in enumerate(positions):
            u = (x - kisspoint_mm) / span
            u = 0.0 if 0.0 > u else u  # max(u, 0.0)
            u = 1.0 if 1.0 < u else u  # min(u, 1.0)
            torque = capacity * (1.0 - math.sqrt(1.0 - u * u))
            total = torque if i == 0 else total + torque
        return total / len(positions)
