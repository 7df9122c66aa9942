"""Step-time record of the rig: the node (or the CAN-free closed loop) measures each firmware
step with the wall clock, the firmware itself keeps none."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_sim._checks import require_count

__all__ = ["DEFAULT_WINDOW", "StepTimer", "TimingStats"]

DEFAULT_WINDOW = 10000  # step times kept for the p50/p99 figures (100 s of 10 ms steps)


@dataclass(frozen=True)
class TimingStats:
    """Step wall times [us]: count of all steps, p50/p99 over the last `window`, max of all."""

    count: int
    p50_us: float
    p99_us: float
    max_us: float
    window: int


class StepTimer:
    """A small timing record: the last `window` step times in a ring, count and max of all."""

    def __init__(self, window: int = DEFAULT_WINDOW) -> None:
        require_count("window", window, 1)
        self._ring = np.zeros(window)
        self._count = 0
        self._max = 0.0

    def record(self, time_us: float) -> None:
        self._ring[self._count % self._ring.size] = time_us
        self._count += 1
        self._max = max(self._max, time_us)

    @property
    def stats(self) -> TimingStats:
        n = min(self._count, self._ring.size)
        if n == 0:
            return TimingStats(0, math.nan, math.nan, math.nan, self._ring.size)
        p50, p99 = np.percentile(self._ring[:n], [50.0, 99.0])
        return TimingStats(self._count, float(p50), float(p99), self._max, self._ring.size)
