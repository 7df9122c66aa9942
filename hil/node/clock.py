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


IDLE_TIMEOUT_S = {Clock.REALTIME: 1.0, Clock.LOCKSTEP: 30.0}
"""How long a follower waits for the next authentic tick of the run it joined before it ends
(`hil node --idle-timeout`): a realtime plant ticks every 10 ms; a lockstep one may wait on
its replies and its recorder."""
FOLLOWER_TIMEOUT_S = 5.0
"""How long a lockstep plant waits for a follower that stopped answering before the run fails
(`hil node --follower-timeout`)."""
