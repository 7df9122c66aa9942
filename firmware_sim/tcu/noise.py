"""A speed sensor's noise, measured online from its own samples.

Second differences d_k = y_k - 2 y_k-1 + y_k-2 of a sampled speed y = w + n carry the noise as
6 sigma^2 (white n) and the true speed's change of acceleration, which is next to nothing at the
10 ms frame (a 20 Nm step of the torque on the crank, J_ef = 0.2 kg m^2, makes 0.01 rad/s in d;
the rig's crank noise makes 0.49). So sigma^2 = E[d^2] / 6: an exponential mean over
`window_steps` frames, each d^2 limited to `clip` times the running mean (a lost frame's held
value or a grip does not count as noise), the result within [min_factor, max_factor] times the
nominal standard deviation it starts from. Only consecutive fresh samples form a difference.
The filters that take a sensor's noise as a parameter (`ClutchTorqueKalman`,
`WheelSpeedObserver`) then fuse it at its measured weight instead of a calibration's: sensors
three times noisier than the calibration made the clutch-torque estimate's error 13 Nm at most
(8 at the nominal noise is the goal). Shaped for a C port: scalars only.
"""

from __future__ import annotations

import math

from firmware_sim._checks import require_positive

__all__ = ["SensorNoise", "SpeedNoiseEstimator"]


class SpeedNoiseEstimator:
    """`update(sample)` every frame (NaN: no sample), `std` the noise's standard deviation."""

    def __init__(
        self,
        nominal_std: float,
        window_steps: int = 200,
        clip: float = 9.0,
        min_factor: float = 0.5,
        max_factor: float = 5.0,
    ) -> None:
        require_positive("nominal_std", nominal_std)
        require_positive("window_steps", window_steps)
        self._nominal = nominal_std
        self._alpha = 1.0 / window_steps
        self._clip = clip
        self._low, self._high = min_factor * nominal_std, max_factor * nominal_std
        self._mean_d2 = 6.0 * nominal_std * nominal_std
        self._last = (math.nan, math.nan)  # the two samples before this one

    @property
    def std(self) -> float:
        sigma = math.sqrt(self._mean_d2 / 6.0)
        return min(max(sigma, self._low), self._high)

    def update(self, sample: float) -> None:
        """This frame's sample (NaN or a held one: pass NaN, the differences restart)."""
        y1, y2 = self._last
        self._last = (sample, y1)
        if not (math.isfinite(sample) and math.isfinite(y1) and math.isfinite(y2)):
            return
        d = sample - 2.0 * y1 + y2
        d2 = min(d * d, self._clip * self._mean_d2)
        self._mean_d2 += self._alpha * (d2 - self._mean_d2)


class SensorNoise:
    """The TCU's three speed sensors (crank, clutch disc, wheel), each a `SpeedNoiseEstimator`
    from its nominal noise: `update` with each step's samples and whether they are new."""

    def __init__(self, engine_std: float, clutch_std: float, wheel_std: float) -> None:
        self.engine = SpeedNoiseEstimator(engine_std)
        self.clutch = SpeedNoiseEstimator(clutch_std)
        self.wheel = SpeedNoiseEstimator(wheel_std)

    def update(
        self,
        engine_rad_s: float,
        clutch_rad_s: float,
        wheel_rad_s: float,
        fresh_ecu: bool,
        fresh_driveline: bool,
    ) -> None:
        nan = math.nan
        self.engine.update(engine_rad_s if fresh_ecu else nan)
        self.clutch.update(clutch_rad_s if fresh_driveline else nan)
        self.wheel.update(wheel_rad_s if fresh_driveline else nan)
