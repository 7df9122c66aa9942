"""The inbox of a node: the latest accepted typed message of each input, with receive-timeout
supervision. No CAN here: the CAN node (`hil.node.runtime`) and the CAN-free closed loop
(`hil.run.closedloop`) both put their messages in one, so both time inputs out alike.

A message is valid while it was received within `TIMEOUT_CYCLES` of its DBC cycle time.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Generic, NamedTuple, TypeVar

from firmware_sim.timebase import STEP_S
from hil.protocol.messages import CanMessage

TIMEOUT_CYCLES = 3

M = TypeVar("M", bound=CanMessage)


class Rx(NamedTuple, Generic[M]):
    """One input as a node sees it at a step: the latest accepted message (None before the
    first), whether it is still valid (received within its timeout) and whether it is fresh
    (a frame of it was accepted since the last step: AUTOSAR COM's update bit; a valid input
    that is not fresh carries the last frame's values again). (A named tuple: a node builds
    one per input and step.)"""

    message: M | None
    valid: bool
    fresh: bool = True


class Inbox:
    """Latest valid message of each input (by DBC name), with receive-timeout supervision."""

    def __init__(
        self,
        cycle_times_s: Mapping[str, float | None],
        timeout_cycles: int = TIMEOUT_CYCLES,
    ) -> None:
        """`cycle_times_s`: DBC cycle time of each input message (None: one step)."""
        self.timeouts_s = {
            name: timeout_cycles * (cycle or STEP_S) + 1e-9 for name, cycle in cycle_times_s.items()
        }
        self._latest: dict[str, Any] = {}  # by NAME: `rx`'s class's own (`put`)
        self._rx_time: dict[str, float] = {}
        self._timed_out: set[str] = set()
        self._put_since: set[str] = set()  # accepted since the last `supervise`
        self._fresh: set[str] = set()  # accepted between the last two `supervise` calls
        self.now_s = 0.0

    def put(self, name: str, message: CanMessage, now_s: float) -> None:
        self._latest[name] = message
        self._rx_time[name] = now_s
        self._put_since.add(name)

    def fresh(self, name: str) -> bool:
        """A frame of `name` was accepted since the step before the current one."""
        return name in self._fresh

    def latest(self, name: str) -> CanMessage | None:
        return self._latest.get(name)

    def valid(self, name: str) -> bool:
        """Received and not older than its timeout at the current step."""
        t = self._rx_time.get(name)
        return t is not None and self.now_s - t <= self.timeouts_s[name]

    def rx(self, message_type: type[M]) -> Rx[M]:
        """The input `message_type` (a class of `hil.protocol.messages`) as the node sees it now."""
        name = message_type.NAME
        return Rx(self._latest.get(name), self.valid(name), name in self._fresh)

    def supervise(self, now_s: float) -> tuple[list[str], list[str]]:
        """Set the step time (the messages accepted since the last call are this step's
        fresh ones); return the messages that timed out and that recovered since last call."""
        self.now_s = now_s
        self._fresh, self._put_since = self._put_since, set()
        lost, back = [], []
        rx_time, timed_out = self._rx_time, self._timed_out
        for name, timeout_s in self.timeouts_s.items():
            t = rx_time.get(name)
            if t is None:  # never received: neither lost nor back
                continue
            if now_s - t <= timeout_s:  # valid (`valid`)
                if name in timed_out:
                    timed_out.discard(name)
                    back.append(name)
            elif name not in timed_out:
                timed_out.add(name)
                lost.append(name)
        return lost, back
