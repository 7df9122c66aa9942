"""A run's faults (`FaultPlan`): which act where, and what each node need not wait for.

A fault acts where a real one would: delivery faults (drop, delay) on a node's port
(`hil.faults.delivery`), sender faults (corrupt_crc, freeze_counter, stuck_signal) and the
blackout of a message in the sender's stack, before its frame reaches the wire
(`hil.faults.sender`), sensor, actuator and kiss-shift faults in the plant
(`hil.faults.plant`), attacks (spoof, replay, flood, error_frames) from outside on the wire, at
every port (`hil.faults.attack`), kill and restart on a node (`hil.faults.process`).

In lockstep (and ``hil sim``) a node waits for its inputs of each step; `absent` says which
frames a fault keeps off the wire at a step, so no node (and no recorder) waits for them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from firmware_sim.timebase import STEP_S
from hil.faults.spec import FaultSpec, default_protocol
from hil.protocol import Protocol
from hil.protocol.roles import Role

DELIVERY = ("drop", "delay")
SENDER = ("blackout", "corrupt_crc", "freeze_counter", "stuck_signal")
PLANT = ("sensor", "actuator", "kiss_shift")
ATTACK = ("spoof", "replay", "flood", "error_frames")
PROCESS = ("kill", "restart")


def first_step(t_s: float) -> int:
    """The first step at or after time `t_s`."""
    return max(0, math.ceil(t_s / STEP_S - 1e-9))


@dataclass
class FaultPlan:
    """The faults of one run, in order (scenario's first, then the command line's)."""

    specs: Sequence[FaultSpec]
    run_seed: int
    protocol: Protocol = field(default_factory=default_protocol)

    def __post_init__(self) -> None:
        self.specs = tuple(self.specs)
        self._absent: dict[tuple[str, int], frozenset[str]] = {}

    def __bool__(self) -> bool:
        return bool(self.specs)

    def of(self, kinds: Sequence[str]) -> list[FaultSpec]:
        return [s for s in self.specs if s.kind in kinds]

    def sender_of(self, spec: FaultSpec) -> str:
        """The node (ecu, tcu, plant) that sends the message of a sender-side fault."""
        name = spec.message or str(spec.signal).partition(".")[0]
        senders = self.protocol.spec(name).senders
        return next(r.value for r in Role if r.node in senders)

    def delivery_for(self, role: str) -> list[FaultSpec]:
        """Drops and delays on delivery to node `role`."""
        inputs = set(self.protocol.received_by(role.upper()))
        return [
            s
            for s in self.of(DELIVERY)
            if (s.target == role or s.target is None) and (s.message is None or s.message in inputs)
        ]

    def sender_for(self, role: str) -> list[FaultSpec]:
        return [s for s in self.of(SENDER) if self.sender_of(s) == role]

    def down(self, role: str) -> tuple[int, float] | None:
        """The steps [first, end) in which node `role` is down (killed or restarting), if any."""
        for s in self.of(PROCESS):
            if s.node == role:
                end = math.inf if s.kind == "kill" else first_step(s.end_s)
                return first_step(s.start_s), end
        return None

    def absent(self, role: str, step: int) -> frozenset[str]:
        """Messages a fault keeps off the wire at `step` that `role` (a node or ``recorder``)
        would otherwise wait for: blackouts, a lost crank sensor, a node that is down."""
        key = (role, step)
        cached = self._absent.get(key)
        if cached is not None:
            return cached
        t = step * STEP_S
        names: set[str] = set()
        for s in self.specs:
            if s.kind == "blackout" and s.active(t):
                names.update(self.protocol.with_crypto(str(s.message)))
            elif s.kind == "sensor" and s.mode == "lost" and s.active(t):
                names.add("PLANT_Crank")
            elif s.kind in PROCESS:
                lo, hi = self.down(str(s.node)) or (0, 0)
                if lo <= step < hi:
                    names.update(self.protocol.sent_by(str(s.node).upper()))
        if len(self._absent) > 4096:
            self._absent.clear()
        out = self._absent[key] = frozenset(names)
        return out
