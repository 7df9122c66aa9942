"""Faults put in place on one node (`install`): its port, its sender hook, its plant faults.

The same code runs in ``hil sim`` (one process, the in-process bus) and in each process of
``hil run`` / ``hil node``, so a fault has the same effect in both: the frames a port sees and
the steps a node takes are the same, and every random draw is seeded per fault.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import can

from firmware_sim.timebase import STEP_S
from hil.faults.attack import Attackers
from hil.faults.delivery import FaultPort, PortClock, since_first_tick
from hil.faults.plan import PLANT, FaultPlan
from hil.faults.plant import FaultyPlant
from hil.faults.record import FaultLog
from hil.faults.sender import SenderFaults
from hil.node.adapters.base import Adapter, NodeAdapter

if TYPE_CHECKING:
    from hil.node.runtime import Node


class NodeFaults:
    """The faults of node `role`: `port` (its bus), `log`; `attach` binds them to the node."""

    def __init__(
        self,
        role: str,
        plan: FaultPlan,
        bus: can.BusABC,
        *,
        clock: str,
        name: str,
        reopen: Callable[[], can.BusABC] | None = None,
        instance: int = 0,
        tap: Any = None,
        **guard: Any,
    ) -> None:
        """`tap`: the port's copy of a CAN wire model (`hil.run.wire.WireTap`): the attack
        frames go onto that wire (not straight to the node)."""
        self.role = role
        self.plan = plan
        self.clock = clock
        self.log = FaultLog(role)
        self._node: Node | None = None
        own_step = self._node_step if role == "plant" else None
        self.port_clock = PortClock(plan.protocol, own_step=own_step)
        if clock == "realtime":  # wall time from the run's start: the plant's, or the first tick
            self.port_clock.wall = (
                self._node_now_s if role == "plant" else since_first_tick(self.port_clock)
            )
        self.port = FaultPort(
            bus, role, plan, self.port_clock, self.log, name=name, reopen=reopen, **guard
        )
        # every port gets the same attack frames; the recorder's writes them to the record
        attackers = Attackers.of(plan, self.log if role == "recorder" else None)
        if tap is None:
            self.port.attacks = attackers
        else:
            tap.attackers = attackers
        down = plan.down(role)
        if instance > 0 and down is not None:
            self.port.dormant_until = int(down[1])

    def _node_step(self) -> int:
        assert self._node is not None  # attached before its port receives
        return self._node.step_index

    def _node_now_s(self) -> float:
        assert self._node is not None  # attached before its port receives
        return self._node._now_s()

    def wrap_adapter(self, adapter: Adapter) -> NodeAdapter:
        specs = self.plan.of(PLANT)
        if self.role != "plant" or not specs:
            return adapter
        from hil.node.adapters.plant import PlantAdapter  # (the plant's process only)

        assert isinstance(adapter, PlantAdapter)  # the plant node's (`build_adapter`)
        return FaultyPlant(adapter, specs, self.log)

    def attach(self, node: Node) -> None:
        """Bind to the node: it is told of withheld frames, waits for no absent one, and its
        sender gets the sender-side faults."""
        self._node = node
        self.port.withheld = node.withheld
        session = getattr(node, "session", None)
        if self.port.dormant_until and session is not None:
            # a fresh instance joins at its restart's step: its SecOC time base before the
            # first tick (it judges the plant's frames of that step, which precede the tick)
            session.step = self.port.dormant_until
        if self.clock == "lockstep":
            node.absent = lambda step: self.plan.absent(self.role, step)
        specs = self.plan.sender_for(self.role)
        if specs:
            node.sender.fault_hook = SenderFaults(specs, self.plan, self._now_s, self.log)

    def _now_s(self) -> float:
        node = self._node
        if self.port_clock.wall is not None:
            return self.port_clock.wall()
        if self.role == "plant":
            assert node is not None  # attached before its sender sends
            return node.step_index * STEP_S
        return max(self.port_clock.last_tick, 0) * STEP_S

    @property
    def dead(self) -> bool:
        return self.port.dead
