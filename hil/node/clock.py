"""How a node steps (docs/architecture.md, "The clocks"): on its own 10 ms task
(``realtime``) or on the plant's tick (``lockstep``). One default for every entry point."""

from __future__ import annotations

from enum import StrEnum

__all__ = ["DEFAULT_CLOCK", "Clock"]


class Clock(StrEnum):
    REALTIME = "realtime"
    """The node's own task at absolute 10 ms release times; the plant ticks at its own."""
    LOCKSTEP = "lockstep"
    """The plant is the master: each follower steps on its tick, the plant waits for them."""


DEFAULT_CLOCK = Clock.REALTIME
"""The clock of `hil run` and `hil node` given none (a bench runs on the wall clock)."""
