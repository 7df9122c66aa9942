"""Phase and regularity of the nodes' frames against the plant's step, from a bus log's timestamps.

In a realtime run every node keeps its own 10 ms clock, so the ECU and the TCU release at some
phase after the plant's step (its sensor frames and `HIL_Tick`), with jitter. A frame that
lands on the other side of a plant step than usual is a step lost (no frame of that node in
one plant period) next to a step doubled (two in the next): the receiver then sees a stale
sample once and skips one - which the firmware's per-frame models (the clutch-torque
estimator's speed difference, the lag compensations) take as a real change.

`node_phases(frames)` takes (timestamp, message name) pairs in log order and returns, per sending
message of interest, the phase after the latest `HIL_Tick` (percentiles, ms) and how many plant
periods held 0, 1 or more of its frames. For `hil sim` and lockstep runs the timestamps are the
simulated step times (`hil.run.processes`), so the phases say nothing there; the counts are all 1.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from hil.protocol.timebase import TICK

__all__ = ["FrameTimes", "PhaseFigures", "node_phases", "PHASE_FRAMES", "PHASE_MESSAGES"]

#: One 10 ms frame of each node that a receiver depends on.
PHASE_MESSAGES = ("ECU_EngineStatus", "TCU_ClutchCmd")
#: The input a node's step needs from another node of the same plant step (the TCU's step
#: estimates from the ECU's frame of that step, as in lockstep).
SAME_STEP_INPUT = {"TCU_ClutchCmd": "ECU_EngineStatus"}
#: The messages whose frames `node_phases` reads besides the tick (the rest it skips).
PHASE_FRAMES = tuple(dict.fromkeys((*PHASE_MESSAGES, *SAME_STEP_INPUT.values())))


@dataclass(frozen=True)
class PhaseFigures:
    """One message's frames against the plant's steps.

    phase_ms: p5, p50, p95 and max of (frame time - latest HIL_Tick time) [ms];
    periods_without, periods_with_one, periods_with_more: plant periods (tick to tick) with no
    frame of it (a step lost), exactly one, two or more (a step doubled);
    same_step_input_share: for a message of SAME_STEP_INPUT, the share of its frames that
    followed that input's frame of the same plant period (1 in lockstep; None otherwise).
    """

    phase_ms: tuple[float, float, float, float]
    periods_without: int
    periods_with_one: int
    periods_with_more: int
    same_step_input_share: float | None = None


class FrameTimes:
    """(timestamp, message name) of frames in log order, as two flat arrays (9 bytes a frame,
    not a tuple each: an hour's log keeps it small). `names`: the messages it keeps (None:
    every one, indexed as first seen; at most 256)."""

    def __init__(self, names: Iterable[str] | None = None) -> None:
        self.open = names is None
        self.names: list[str] = list(names or ())
        self._index = {name: i for i, name in enumerate(self.names)}
        self._times = array("d")
        self._codes = array("B")

    @classmethod
    def of(cls, frames: Iterable[tuple[float, str]]) -> FrameTimes:
        out = cls()
        for t, name in frames:
            out.add(t, name)
        return out

    def add(self, timestamp: float, name: str) -> None:
        code = self._index.get(name)
        if code is None:
            if not self.open:
                return
            code = self._index[name] = len(self.names)
            self.names.append(name)
        self._times.append(timestamp)
        self._codes.append(code)

    def __len__(self) -> int:
        return len(self._times)

    def __iter__(self) -> Iterator[tuple[float, str]]:
        names = self.names
        return ((t, names[c]) for t, c in zip(self._times, self._codes, strict=True))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps, codes: index into `names`), views of the arrays."""
        return np.frombuffer(self._times, dtype=float), np.frombuffer(self._codes, dtype=np.uint8)

    def code(self, name: str) -> int:
        """The index of `name` in `names`; -1 if it has none (no frame of it can be here)."""
        return self._index.get(name, -1)


def node_phases(
    frames: FrameTimes | Iterable[tuple[float, str]], messages: Iterable[str] = PHASE_MESSAGES
) -> dict[str, PhaseFigures]:
    """The figures of each of `messages` that appears after the first tick (see the module doc);
    computed on the arrays of `FrameTimes` (any iterable of pairs is made one)."""
    ft = frames if isinstance(frames, FrameTimes) else FrameTimes.of(frames)
    times, codes = ft.arrays()
    is_tick = codes == ft.code(TICK)
    period = np.cumsum(is_tick) - 1  # the latest tick at or before each frame; -1: none yet
    n_ticks = int(np.count_nonzero(is_tick))
    tick_times = times[is_tick]
    after_tick = (period >= 0) & ~is_tick
    index = np.arange(len(codes))
    out = {}
    for name in sorted(set(messages)):
        mine = after_tick & (codes == ft.code(name))
        if not mine.any() or n_ticks < 2:  # no frame, or no closed period
            continue
        where = period[mine]
        phases = (times[mine] - tick_times[where]) * 1e3
        n = np.bincount(where, minlength=n_ticks)[: n_ticks - 1]  # the last period may be cut
        p5, p50, p95 = np.percentile(phases, [5, 50, 95])
        share = None
        if name in SAME_STEP_INPUT:
            share = float(np.mean(_after_input(ft, after_tick, period, index, mine, name)))
        out[name] = PhaseFigures(
            phase_ms=(float(p5), float(p50), float(p95), float(np.max(phases))),
            periods_without=int(np.count_nonzero(n == 0)),
            periods_with_one=int(np.count_nonzero(n == 1)),
            periods_with_more=int(np.count_nonzero(n >= 2)),
            same_step_input_share=share,
        )
    return out


def _after_input(
    ft: FrameTimes,
    after_tick: np.ndarray,
    period: np.ndarray,
    index: np.ndarray,
    mine: np.ndarray,
    name: str,
) -> np.ndarray:
    """For each frame of `name` (`mine`): did its SAME_STEP_INPUT's frame come before it in the
    same plant period?"""
    _, codes = ft.arrays()
    inputs = after_tick & (codes == ft.code(SAME_STEP_INPUT[name]))
    first = np.full(int(period.max()) + 1, len(codes))  # first input frame per period
    np.minimum.at(first, period[inputs], index[inputs])
    return first[period[mine]] < index[mine]
