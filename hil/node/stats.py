"""A node's statistics (``nodes/<role>.json``): steps, timing, receive counts, its events."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hil.node.timing import StepTimes
from hil.protocol import Receiver

EVENTS_KEPT = 1000
"""A node's events (receive timeouts, recoveries) kept for its statistics; beyond them only
counted (``events_total``): a run that keeps losing an input holds no list per step. Its
console (``nodes/<role>.txt``) has every one."""


@dataclass
class NodeStats:
    role: str
    clock: str
    steps: int = 0
    deadline_misses: int = 0
    reply_timeouts: int = 0
    tx_frames: int = 0
    run_s: float = 0.0
    """Wall time of `Node.run` (a follower's includes the wait for the first tick)."""
    cpu_s: float = 0.0
    """CPU time of this process during `Node.run`."""
    jitter_us: StepTimes = field(default_factory=StepTimes)
    step_us: StepTimes = field(default_factory=StepTimes)
    events: list[dict[str, Any]] = field(default_factory=list)
    """The first `EVENTS_KEPT` events (`event`)."""
    events_total: int = 0
    last_tick_to_exit_s: float | None = None
    """From the last tick (a follower's last authentic one, the plant's last sent) to the end
    of `Node.run`; None without a tick."""

    def event(self, record: dict[str, Any]) -> None:
        """One event of the node (kept while fewer than `EVENTS_KEPT` are, counted always)."""
        self.events_total += 1
        if len(self.events) < EVENTS_KEPT:
            self.events.append(record)

    def summary(
        self, receiver: Receiver, rx_errors: dict[str, int] | None = None, filtered: int = 0
    ) -> dict[str, Any]:
        """`filtered`: frames the bus's acceptance filter kept out (counted as ignored)."""
        rx = receiver.stats
        return {
            "role": self.role,
            "clock": self.clock,
            "steps": self.steps,
            "deadline_misses": self.deadline_misses,
            "reply_timeouts": self.reply_timeouts,
            "jitter_us": self.jitter_us.summary(),
            "step_us": self.step_us.summary(),
            "tx_frames": self.tx_frames,
            "run_s": round(self.run_s, 6),
            "cpu_s": round(self.cpu_s, 6),
            "rx_accepted": rx.accepted,
            "rx_ignored": rx.ignored + filtered,
            "rx_lost": rx.lost,
            "rx_rejected": {reason.value: n for reason, n in rx.rejected.items()},
            "rx_errors": dict(rx_errors or {}),
            "events": self.events,
            "events_total": self.events_total,
            "last_tick_to_exit_s": self.last_tick_to_exit_s,
        }
