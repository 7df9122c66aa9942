"""One node in this process (`run_node`): what `hil node` runs, alone against a bench or as one
of the three processes of `hil run` (`hil.run.run_processes`)."""

from __future__ import annotations

import gc
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hil.adapters import build_adapter
from hil.bus import BusSpec, open_bus
from hil.faults.install import NodeFaults
from hil.faults.plan import FaultPlan
from hil.faults.spec import FaultSpec
from hil.node import Node
from hil.protocol import Protocol
from hil.rxguard import GuardedBus
from hil.scenario import Scenario

START_POLL_S = 0.001
"""How often a node waiting for its start signal looks for it."""


class NodeDied(RuntimeError):
    """A node ended on purpose at its `die_at_step` (a test hook for a crashing node)."""


def run_node(
    role: str,
    spec: BusSpec,
    scenario: Scenario,
    *,
    clock: str,
    seed: int | None = None,
    stats_path: str | os.PathLike[str] | None = None,
    ready_path: str | os.PathLike[str] | None = None,
    start_path: str | os.PathLike[str] | None = None,
    exit_with_parent: bool = False,
    idle_timeout_s: float = 30.0,
    die_at_step: int | None = None,
    run_id: int | None = None,
    log_ack: bool = False,
    faults: Sequence[FaultSpec] = (),
    fault_instance: int = 0,
    faults_path: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Run node `role` until the scenario ends (plant) or the plant says it has (followers).

    `ready_path` is written once the node listens; with `start_path` the node then waits until
    that file exists before it runs (the parent's go for the plant, once the followers listen;
    at most `idle_timeout_s`). `die_at_step` (a test hook): the node stops sending once it
    reaches that step and raises `NodeDied`, as a crashing node; its statistics are written
    all the same (as on any exception and on SIGTERM).
    `log_ack`: a lockstep plant also waits for the recorder's HIL_LogAck of each step.
    `faults` (after the scenario's) act on this node (`hil.faults`), events to `faults_path`;
    `fault_instance` 1: a restarted node's fresh instance. A killed node ends without error.
    """
    protocol = Protocol()
    print(f"{role.upper()}: protocol {protocol.version}", file=sys.stderr, flush=True)
    adapter = build_adapter(role, scenario, seed)
    stop = {"flag": False}
    parent = os.getppid()

    def on_signal(signum: int, frame: Any) -> None:  # noqa: ARG001
        stop["flag"] = True

    bus, injected = _node_bus(role, spec, scenario, seed, clock, faults, fault_instance)
    if injected is not None:
        adapter = injected.wrap_adapter(adapter)
    previous = signal.signal(signal.SIGTERM, on_signal)
    try:
        node = Node(adapter, bus, protocol, clock, run_id=run_id)
        node.wait_log_ack = log_ack
        if injected is not None:
            injected.attach(node)
        # What start-up built (modules, DBC, firmware) lives as long as the process: out of the
        # collector's way, full collections during the run and the exit skip it.
        gc.freeze()
        if ready_path:
            Path(ready_path).write_text(str(os.getpid()))

        def dying() -> bool:
            return die_at_step is not None and node.step_index >= die_at_step

        def should_stop() -> bool:
            parent_gone = exit_with_parent and os.getppid() != parent
            killed = injected is not None and injected.dead
            return stop["flag"] or parent_gone or dying() or killed

        if start_path:
            _wait_for_start(Path(start_path), should_stop, idle_timeout_s)
        try:
            with _profiled(role):
                node.run(should_stop=should_stop, idle_timeout_s=idle_timeout_s)
            if dying() and not stop["flag"]:
                raise NodeDied(f"died at step {node.step_index} (--die-at-step, a test hook)")
            if injected is not None and injected.dead:
                print(f"{role.upper()}: killed by fault at step {node.step_index}", file=sys.stderr)
        finally:
            summary = node.write_stats(stats_path) if stats_path else node.summary()
            if injected is not None and faults_path:
                injected.log.write(Path(faults_path))
    finally:
        signal.signal(signal.SIGTERM, previous)
        bus.shutdown()
    return summary


def _node_bus(
    role: str,
    spec: BusSpec,
    scenario: Scenario,
    seed: int | None,
    clock: str,
    faults: Sequence[FaultSpec],
    instance: int,
) -> tuple[Any, NodeFaults | None]:
    """The node's guarded bus, with its faults (`hil.faults.install`) when there are any."""
    plan = FaultPlan((*scenario.faults, *faults), scenario.run.seed if seed is None else seed)
    if not plan:
        return GuardedBus(open_bus(spec), name=spec.describe(), reopen=lambda: open_bus(spec)), None
    injected = NodeFaults(
        role, plan, open_bus(spec), clock=clock, name=spec.describe(),
        reopen=lambda: open_bus(spec), instance=instance,
    )  # fmt: skip
    return injected.port, injected


def _wait_for_start(path: Path, should_stop: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if should_stop():
            return  # the run below ends at once
        if time.monotonic() > deadline:
            raise TimeoutError(f"no start signal ({path}) within {timeout_s:.0f} s")
        time.sleep(START_POLL_S)


PROFILE_ENV = "CLUTCH_HIL_PROFILE_DIR"


@contextmanager
def _profiled(role: str) -> Iterator[None]:
    """With ``CLUTCH_HIL_PROFILE_DIR`` set: cProfile the node's run into ``<dir>/<role>.prof``."""
    folder = os.environ.get(PROFILE_ENV)
    if not folder:
        yield
        return
    import cProfile

    profile = cProfile.Profile()
    profile.enable()
    try:
        yield
    finally:
        profile.disable()
        Path(folder).mkdir(parents=True, exist_ok=True)
        profile.dump_stats(Path(folder) / f"{role}.prof")
