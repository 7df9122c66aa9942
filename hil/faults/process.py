"""Faults of a node process: ``kill`` (the ECU or the TCU stops at `start_s` for the rest of
the run) and ``restart`` (down from `start_s` for `duration_s`, then a fresh instance: new
firmware state, alive counters from 0, receivers without history).

Both ``hil sim`` and a process run do it the same way: the node's port delivers nothing from
the step of `start_s` on (`hil.faults.delivery.FaultPort.dead`), so the node stops stepping and
sending (a process then exits, status 0, "killed by fault"); the fresh instance exists from the
start of the run (in a process run: a second process, ``nodes/<role>.2.*``) and takes no frame
before the step of its restart, then joins on that step's frames and tick. Nobody waits for a
down node's frames (`hil.faults.plan.FaultPlan.absent`). The plant is the rig's master: it
cannot be killed (its death is a failure of the rig, reported as such).
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

import can

from hil.faults.install import NodeFaults
from hil.faults.plan import FaultPlan
from hil.faults.record import FILE, EventSpool, Source, spool_file, write_events
from hil.node.clock import Clock
from hil.protocol.roles import ROLE_NAMES
from hil.transport.guard import GuardedBus

FOLLOWERS = ("ecu", "tcu")


def restarted_roles(plan: FaultPlan) -> list[str]:
    return [str(s.node) for s in plan.of(("restart",))]


def killed_roles(plan: FaultPlan) -> list[str]:
    return [str(s.node) for s in plan.of(("kill", "restart"))]


class SimFaults:
    """The faults of ``hil sim``: a port per node and the recorder, the restarted instances."""

    def __init__(
        self,
        plan: FaultPlan,
        open_bus: Callable[[], can.BusABC],
        taps: dict[str, Any] | None = None,
    ) -> None:
        """`taps`: each port's copy of the CAN wire model (`hil.run.wire.WireTap`), which
        then sends the attack frames."""
        self.plan = plan
        self.open_bus = open_bus
        self.taps = taps or {}
        self.installed: dict[str, NodeFaults] = {}

    def port(self, role: str, bus: can.BusABC, instance: int = 0) -> Any:
        key = role if instance == 0 else f"{role}.{instance + 1}"
        if not self.plan:  # no faults: the guarded bus alone (as a process run's node)
            return GuardedBus(bus, name=key, pass_error_frames=role == "recorder")
        tap = self.taps.get(key)
        nf = NodeFaults(
            role, self.plan, bus, clock=Clock.LOCKSTEP, name=key, instance=instance,
            pass_error_frames=role == "recorder", tap=tap,
        )  # fmt: skip
        self.installed[key] = nf
        return nf.port

    def adapter(self, role: str, adapter: Any) -> Any:
        nf = self.installed.get(role)
        return adapter if nf is None else nf.wrap_adapter(adapter)

    def attach(self, key: str, node: Any) -> None:
        nf = self.installed.get(key)
        if nf is not None:
            nf.attach(node)

    def nodes(
        self,
        stack: ExitStack,
        adapters: dict[str, Any],
        buses: dict[str, Any],
        make: Callable[[Any, Any, str], Any],
        fresh: Callable[[str], Any],
    ) -> tuple[dict[str, Any], list[Any], list[Any], dict[str, Any]]:
        """The nodes of ``hil sim`` on their fault ports: the three nodes (`make(adapter, port,
        name)`), the followers in stepping order with the fresh instances of restarted nodes
        (their adapters from `fresh(role)`), those instances, and the ports by role."""
        ports = {role: self.port(role, bus) for role, bus in buses.items()}
        nodes = {}
        for role in ROLE_NAMES:
            nodes[role] = make(self.adapter(role, adapters[role]), ports[role], role)
            self.attach(role, nodes[role])
        extra = []
        for role in restarted_roles(self.plan):
            bus = self.open_bus()
            stack.callback(bus.shutdown)
            key = f"{role}.2"
            node = make(self.adapter(role, fresh(role)), self.port(role, bus, instance=1), key)
            self.attach(key, node)
            extra.append(node)
        followers = [nodes["ecu"], nodes["tcu"], *extra]
        followers.sort(key=lambda n: n.adapter.role != "ECU")
        return nodes, followers, extra, ports

    def write(self, run_dir: Any, extra: EventSpool | None = None) -> None:
        """``faults.jsonl``: every port's record and `extra` (the hooks'), merged."""
        sources: list[Source] = [nf.log.events for nf in self.installed.values()]
        write_events(run_dir / FILE, [*sources, extra if extra is not None else []])


class ProcessFaults:
    """The faults of a process run (`hil.run.processes.run_processes`): each node's ``--fault`` options and
    fault record, the fresh processes of restarted nodes, the recorder's port (attack frames on
    the wire reach the log too) and what it need not wait for, and the merged record."""

    def __init__(self, plan: FaultPlan, cli_faults: Any, nodes_dir: Any) -> None:
        self.plan = plan
        self.cli_faults = tuple(cli_faults)
        self.nodes_dir = nodes_dir
        self.recorder: NodeFaults | None = None

    def node_args(self, role: str) -> list[str]:
        (self.nodes_dir / f"{role}.faults.jsonl").unlink(missing_ok=True)
        if not self.plan:
            return []
        args = [a for f in self.cli_faults for a in ("--fault", f.text)]
        return [*args, "--faults-file", str(self.nodes_dir / f"{role}.faults.jsonl")]

    def args(self, roles: Any, node_args: dict[str, list[str]]) -> dict[str, list[str]]:
        """Each role's extra node arguments: its faults, then `node_args`'s."""
        return {r: [*self.node_args(r), *node_args.get(r, [])] for r in roles}

    def standby(self, commands: dict[str, list[str]]) -> dict[str, list[str]]:
        """The commands of the fresh instances of restarted nodes (``<role>.2``)."""
        out = {}
        for role in restarted_roles(self.plan):
            (self.nodes_dir / f"{role}.2.faults.jsonl").unlink(missing_ok=True)
            base = str(self.nodes_dir / role)
            cmd = [a.replace(base + ".", base + ".2.") for a in commands[role]]
            out[f"{role}.2"] = [*cmd, "--fault-instance", "1"]
        return out

    def recorder_bus(self, bus: can.BusABC, **guard: Any) -> Any:
        self.recorder = NodeFaults(
            "recorder", self.plan, bus, clock=Clock.LOCKSTEP, pass_error_frames=True, **guard
        )
        return self.recorder.port

    def absent(self, step: int) -> frozenset[str]:
        return self.plan.absent("recorder", step)

    def may_end(self) -> set[str]:
        return set(killed_roles(self.plan))

    def write(self, run_dir: Any) -> None:
        keys = [*FOLLOWERS, "plant", *(f"{r}.2" for r in restarted_roles(self.plan))]
        sources: list[Source] = [spool_file(self.nodes_dir / f"{k}.faults.jsonl") for k in keys]
        if self.recorder is not None:
            sources.append(self.recorder.log.events)
        write_events(run_dir / FILE, sources)
