"""Step-time record of the rig: the node (or the CAN-free closed loop) measures each firmware
step with the wall clock, the firmware itself keeps none."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_sim._checks import require_count

__all__ = ["DEFAULT_WINDOW", "EXACT_SAMPLES", "StepTimer", "StepTimes", "TimingStats"]

DEFAULT_WINDOW = 10000  # step times kept for the p50/p99 figures (100 s of 10 ms steps)
EXACT_SAMPLES = 1 << 16
"""Times a `StepTimes` keeps one by one (655 s of 10 ms steps): its percentiles are exact up
to this count, from its histogram beyond."""
BIN_RATIO = 1.01
"""The histogram's bins, each 1 % wider than the one before: a percentile beyond
`EXACT_SAMPLES` is within 0.5 % of the exact one."""
BINS_FROM_US = 0.01
BINS_TO_US = 1e9
"""The histogram's span [us]; a time below it falls in the first bin, above it in the last."""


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


class StepTimes:
    """A run's step (or jitter) times [us] in fixed memory: the count, the max and p50/p99 of
    every time recorded (`summary`), exact for the first `capacity` times, beyond them from a
    histogram of 1 % bins (`BIN_RATIO`) over [`BINS_FROM_US`, `BINS_TO_US`], within 0.5 %."""

    _LOG_RATIO = math.log(BIN_RATIO)
    _N_BINS = math.ceil(math.log(BINS_TO_US / BINS_FROM_US) / _LOG_RATIO) + 2

    def __init__(self, capacity: int = EXACT_SAMPLES) -> None:
        require_count("capacity", capacity, 1)
        self._exact = np.empty(capacity)
        self._bins = np.zeros(self._N_BINS, dtype=np.int64)
        self.count = 0
        self._min = math.inf
        self._max = -math.inf

    def add(self, time_us: float) -> None:
        n = self.count
        if n < self._exact.size:
            self._exact[n] = time_us
        self.count = n + 1
        if time_us > self._max:
            self._max = time_us
        if time_us < self._min:
            self._min = time_us
        if time_us <= BINS_FROM_US:
            self._bins[0] += 1
        else:  # bin i >= 1 holds (FROM * RATIO^(i-1), FROM * RATIO^i]
            i = math.ceil(math.log(time_us / BINS_FROM_US) / self._LOG_RATIO)
            self._bins[min(max(i, 1), self._N_BINS - 1)] += 1

    def percentile(self, q: float) -> float:
        """The `q`-th percentile of every time recorded (NaN for none): numpy's (linear) while
        every time is kept, beyond that the nearest order statistic's bin."""
        n = self.count
        if n == 0:
            return math.nan
        if n <= self._exact.size:
            return float(np.percentile(self._exact[:n], q))
        index = round(q / 100.0 * (n - 1))  # the order statistic, found in its bin
        b = int(np.searchsorted(np.cumsum(self._bins), index, side="right"))
        if b == 0:
            return self._min
        centre = BINS_FROM_US * BIN_RATIO ** (b - 0.5)  # geometric middle of bin b
        return float(min(max(centre, self._min), self._max))

    def summary(self) -> dict[str, float | None]:
        """``{"p50", "p99", "max"}`` (None for no time), as a node's statistics give them."""
        if self.count == 0:
            return {"p50": None, "p99": None, "max": None}
        return {"p50": self.percentile(50), "p99": self.percentile(99), "max": float(self._max)}
