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

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from hil.protocol.timebase import TICK

__all__ = ["PhaseFigures", "node_phases", "PHASE_FRAMES", "PHASE_MESSAGES"]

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


def node_phases(
    frames: Iterable[tuple[float, str]], messages: Iterable[str] = PHASE_MESSAGES
) -> dict[str, PhaseFigures]:
    """The figures of each of `messages` that appears after the first tick (see the module doc)."""
    wanted = set(messages)
    phases: dict[str, list[float]] = {name: [] for name in wanted}
    counts: list[dict[str, int]] = []
    after_input: dict[str, list[bool]] = {name: [] for name in wanted if name in SAME_STEP_INPUT}
    last_tick: float | None = None
    seen: set[str] = set()  # messages seen since the last tick
    for t, name in frames:
        if name == TICK:
            last_tick = t
            counts.append(dict.fromkeys(wanted, 0))
            seen = set()
        elif last_tick is not None:
            if name in wanted:
                phases[name].append((t - last_tick) * 1e3)
                counts[-1][name] += 1
                if name in after_input:
                    after_input[name].append(SAME_STEP_INPUT[name] in seen)
            seen.add(name)
    closed = counts[:-1]  # the last period may be cut by the end of the run
    out = {}
    for name in sorted(wanted):
        if not phases[name] or not closed:
            continue
        n = np.array([c[name] for c in closed])
        p5, p50, p95 = np.percentile(phases[name], [5, 50, 95])
        out[name] = PhaseFigures(
            phase_ms=(float(p5), float(p50), float(p95), float(np.max(phases[name]))),
            periods_without=int(np.count_nonzero(n == 0)),
            periods_with_one=int(np.count_nonzero(n == 1)),
            periods_with_more=int(np.count_nonzero(n >= 2)),
            same_step_input_share=(
                float(np.mean(after_input[name])) if after_input.get(name) else None
            ),
        )
    return out
