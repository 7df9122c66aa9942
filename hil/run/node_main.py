"""One node in this process (`run_node`): what `hil node` runs, alone against a bench or as one
of the three processes of `hil run` (`hil.run.processes.run_processes`)."""

from __future__ import annotations

import gc
import json
import os
import resource
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hil.errors import RunFailure
from hil.faults.install import NodeFaults
from hil.faults.plan import FaultPlan
from hil.faults.plant import check_plant_faults
from hil.faults.spec import FaultSpec
from hil.node.adapters import build_adapter
from hil.node.clock import FOLLOWER_TIMEOUT_S, IDLE_TIMEOUT_S, Clock
from hil.node.runtime import Node
from hil.protocol import Protocol
from hil.protocol.secoc import AuthConfig
from hil.run.wire import WAIT_S as WIRE_WAIT_S
from hil.run.wire import WirePort, refuse_on_wire, tap_for
from hil.scenario.load import Scenario
from hil.transport.guard import GuardedBus
from hil.transport.spec import BusSpec, open_bus
from hil.transport.wakeup import listening, node_filters, wake_ids

START_POLL_S = 0.001
"""How often a node waiting for its start signal looks for it."""


START_WAIT_S = 30.0
"""How long a node waits for the parent's go (``--start-file``) unless given an idle timeout:
every node of the run is ready first (a fault's standby instance too)."""
PDEATHSIG = signal.SIGUSR2
"""The signal the kernel sends a node of `hil run` when its parent dies (PR_SET_PDEATHSIG)."""
PR_SET_PDEATHSIG = 1


class ParentGone(RunFailure, RuntimeError):
    """The `hil run` that started this node died: the node ends now (its statistics written)."""


def _parent_died(*_: object) -> None:
    raise ParentGone("the parent (hil run) died: this node ends")


def _die_with_parent() -> int:
    """End this node as soon as its parent dies: the kernel's parent-death signal (Linux), whose
    handler raises `ParentGone` out of any wait; elsewhere `should_stop`'s check of the parent.
    Returns the parent's pid."""
    parent = os.getppid()
    signal.signal(PDEATHSIG, _parent_died)
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(PDEATHSIG), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the parent is polled (should_stop)
        return parent
    if os.getppid() != parent:  # it died before the signal was asked for
        _parent_died()
    return parent


class NodeDied(RunFailure, RuntimeError):
    """A node ended on purpose at its `die_at_step` (a test hook for a crashing node)."""

    exit_code = 3


def run_node(
    role: str,
    spec: BusSpec,
    scenario: Scenario,
    *,
    clock: Clock,
    seed: int | None = None,
    stats_path: str | os.PathLike[str] | None = None,
    ready_path: str | os.PathLike[str] | None = None,
    start_path: str | os.PathLike[str] | None = None,
    exit_with_parent: bool = False,
    idle_timeout_s: float | None = None,
    follower_timeout_s: float = FOLLOWER_TIMEOUT_S,
    die_at_step: int | None = None,
    run_id: int | None = None,
    log_ack: bool = False,
    auth: AuthConfig | None = None,
    reply_timeout_s: float = 2.0,
    faults: Sequence[FaultSpec] = (),
    fault_instance: int = 0,
    faults_path: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Run node `role` until the scenario ends (plant) or the plant says it has (followers).

    `ready_path` is written once the node listens; with `start_path` the node then waits until
    that file exists before it runs (the parent's go for the plant, once the followers listen;
    at most `idle_timeout_s`). `die_at_step` (a test hook): the node stops sending once it
    reaches that step and raises `NodeDied`, as a crashing node; its statistics are written
    all the same (as on any exception and on SIGTERM). `log_ack`: a lockstep plant also waits
    for the recorder's HIL_LogAck of each step (`hil.run.recorder`). `auth`: the node's SecOC keys
    and the run's epoch (None: E2E only, ``--no-auth``). `faults` (after the scenario's) act
    on this node (`hil.faults`), events to `faults_path`; `fault_instance` 1: a restarted
    node's fresh instance. A killed node ends without error.
    """
    protocol = Protocol()
    _say(f"{role.upper()}: protocol {protocol.version}, SecOC {_auth_state(auth)}")
    adapter = build_adapter(role, scenario, seed)
    stop = {"flag": False}
    parent = _die_with_parent() if exit_with_parent else os.getppid()
    wake = wake_ids(protocol, adapter, auth is not None, log_ack) if clock == "lockstep" else None
    bus, injected, wire = _node_bus(role, spec, scenario, (seed, clock), faults, fault_instance, wake, auth is not None)  # fmt: skip
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    try:
        node = _node(adapter, bus, injected, protocol, clock, run_id, auth, reply_timeout_s)
        node.wait_log_ack, node.follower_timeout_s, node.wire = log_ack, follower_timeout_s, wire
        start_wait_s = START_WAIT_S if idle_timeout_s is None else idle_timeout_s
        idle_timeout_s = IDLE_TIMEOUT_S[Clock(clock)] if idle_timeout_s is None else idle_timeout_s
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
            _wait_for_start(Path(start_path), should_stop, start_wait_s)
        switches: dict[str, int] = {}
        try:
            with _profiled(role), _switches(switches):
                node.run(should_stop=should_stop, idle_timeout_s=idle_timeout_s)
            if dying() and not stop["flag"]:
                raise NodeDied(f"died at step {node.step_index} (--die-at-step, a test hook)")
            if injected is not None and injected.dead:
                _say(f"{role.upper()}: killed by fault at step {node.step_index}")
        finally:
            summary = _write_summary(node, switches, stats_path)
            if injected is not None and faults_path:
                injected.log.write(Path(faults_path))
    finally:
        signal.signal(signal.SIGTERM, previous)
        bus.shutdown()
    return summary


def _auth_state(auth: AuthConfig | None) -> str:
    return "on" if auth is not None else "off (--no-auth)"


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _node_bus(
    role: str,
    spec: BusSpec,
    scenario: Scenario,
    seed_clock: tuple[int | None, Clock],
    faults: Sequence[FaultSpec],
    instance: int,
    wake: frozenset[int] | None,
    authenticated: bool,
) -> tuple[Any, NodeFaults | None, WirePort | None]:
    """The node's guarded bus, with its faults (`hil.faults.install`) when there are any, and
    its port to the scenario's wire model (`hil.run.wire`, or None); `wake`: the frames that
    alone wake its receive (None: every frame)."""
    seed, clock = seed_clock
    plan = FaultPlan((*scenario.faults, *faults), scenario.run.seed if seed is None else seed)
    check_plant_faults(plan.specs, scenario.plant_params())
    tap = tap_for(role, scenario, plan, authenticated=authenticated, wait_s=WIRE_WAIT_S)
    if tap is not None:  # the port's copy of the wire takes every frame
        refuse_on_wire(plan, clock)
    filters = node_filters(plan.protocol, role) if tap is None else None
    wake = wake if tap is None else None

    def opened() -> Any:
        bus = listening(open_bus(spec), filters, wake)
        return bus if tap is None else WirePort(bus, tap)

    first = opened()
    wire = first if isinstance(first, WirePort) else None
    if not plan:
        return GuardedBus(first, name=spec.describe(), reopen=opened), None, wire
    injected = NodeFaults(
        role, plan, first, clock=clock, name=spec.describe(), reopen=opened, instance=instance,
        tap=tap,
    )  # fmt: skip
    return injected.port, injected, wire


def _node(
    adapter: Any,
    bus: Any,
    injected: NodeFaults | None,
    protocol: Protocol,
    clock: Clock,
    run_id: int | None,
    auth: AuthConfig | None,
    reply_timeout_s: float,
) -> Node:
    """The node on its bus; with faults, its plant faults in the adapter and its faults bound."""
    if injected is not None:
        adapter = injected.wrap_adapter(adapter)
    node = Node(
        adapter,
        bus,
        protocol,
        clock=clock,
        run_id=run_id,
        auth=auth,
        reply_timeout_s=reply_timeout_s,
    )
    if injected is not None:
        injected.attach(node)
    return node


@contextmanager
def _switches(out: dict[str, int]) -> Iterator[None]:
    """The process's context switches meanwhile into `out`: voluntary (a wait for the bus:
    each one a wake-up) and involuntary (preempted)."""
    before = resource.getrusage(resource.RUSAGE_SELF)
    try:
        yield
    finally:
        now = resource.getrusage(resource.RUSAGE_SELF)
        out["voluntary"] = now.ru_nvcsw - before.ru_nvcsw
        out["involuntary"] = now.ru_nivcsw - before.ru_nivcsw


def _write_summary(
    node: Node, switches: dict[str, int], path: str | os.PathLike[str] | None
) -> dict[str, Any]:
    """The node's statistics with its context switches, written to `path` if given."""
    summary = {**node.summary(), "ctx_switches": switches}
    if path:
        Path(path).write_text(json.dumps(summary, indent=2) + "\n")
    return summary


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
