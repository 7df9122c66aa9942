"""What a node runs: an `Adapter` turns its inbox into the typed messages of one step.

No CAN here: the node (`hil.node.runtime`) receives, checks and sends; the adapter maps messages to its
firmware's or the plant's inputs and outputs back to messages (through `hil.node.wiring`). Runtime
facts reach it as a `StepContext`, an argument of its step. `NodeAdapter` is what a node needs
of the object behind it: an `Adapter` is one, and so is a wrapper that forwards to one (the
plant's faults, `hil.faults.plant.FaultyPlant`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Protocol

from firmware_sim._frozen import quick_init
from firmware_sim.timebase import STEP_S
from hil.node.inbox import Inbox
from hil.protocol.messages import CanMessage

__all__ = ["STEP_S", "Adapter", "Frames", "Inbox", "NodeAdapter", "StepContext"]

Frames = list[CanMessage]


@quick_init
@dataclass(frozen=True, slots=True)
class StepContext:
    """What the node runtime knows at one step: its index and time, the deadline misses so far
    and how long the node's previous step took (0 before the first)."""

    step_index: int
    time_s: float
    deadline_misses: int = 0
    last_step_us: float = 0.0


class Adapter(ABC):
    """The object behind a node: turns the inbox into output messages once per step."""

    #: DBC node name (ECU, TCU, PLANT).
    role: str
    #: Lockstep only: input messages that must arrive after the tick before this node steps.
    wait_after_tick: tuple[str, ...] = ()
    #: Lockstep master only: the replies the plant waits for before it advances.
    replies: tuple[str, ...] = ()
    #: Realtime followers: where the node's 10 ms task sits in the plant's cycle, after the
    #: plant's HIL_Tick (a time-triggered schedule: the plant, then the ECU, then the TCU).
    phase_offset_s: float = 0.0
    #: The safe reaction to each input's timeout, as the console and the report say it
    #: (an input not listed: "safe reaction").
    reactions: Mapping[str, str] = MappingProxyType({})

    @abstractmethod
    def step(self, inbox: Inbox, ctx: StepContext) -> Frames:
        """One 10 ms step: read the inbox, return the messages to send (in order)."""

    def finished(self, step_index: int) -> bool:
        """True when the scenario is over (the plant decides; followers never finish on their own)."""
        return False


class NodeAdapter(Protocol):
    """What a node (`hil.node.runtime.Node`) uses of its adapter: the attributes and methods of
    `Adapter` (see there), read-only."""

    @property
    def role(self) -> str: ...

    @property
    def wait_after_tick(self) -> tuple[str, ...]: ...

    @property
    def replies(self) -> tuple[str, ...]: ...

    @property
    def phase_offset_s(self) -> float: ...

    @property
    def reactions(self) -> Mapping[str, str]: ...

    def step(self, inbox: Inbox, ctx: StepContext) -> Frames: ...

    def finished(self, step_index: int) -> bool: ...
