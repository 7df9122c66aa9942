"""Runs: three node processes on one bus (`run_processes`) and the in-process co-simulation on a
copy-free in-process bus (`simulate`, `hil.transport.local`); one node in this process is `hil.run.node_main`.

A run folder holds ``bus.log`` (candump), ``scenario.json`` (every parameter used),
``provenance.json`` (what produced it: `hil.runfolder.provenance`), ``clutch_hil.dbc`` (the DBC it was
made with: `hil.runfolder.dbc`), the nodes' statistics
``nodes/<role>.json`` and their console output ``nodes/<role>.txt``; a simulation with fault
hooks adds its fault record ``faults.jsonl`` (`simulate`); the report adds
``metrics.json`` and the figures.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any, TextIO

import can

from firmware_sim.timebase import STEP_S
from hil.faults.plan import ATTACK, FaultPlan
from hil.faults.plant import check_plant_faults
from hil.faults.process import ProcessFaults
from hil.faults.record import write_specs
from hil.faults.spec import FaultSpec
from hil.node.clock import Clock
from hil.node.runtime import new_run_id
from hil.protocol import Protocol
from hil.run.keys import KEY_STDIN_FLAG, RunAuth, run_auth
from hil.run.recorder import RunRecorder
from hil.run.result import ROLES_START_ORDER, RunResult, closing_bus, record_provenance
from hil.run.supervise import (
    RunError,
    RunInterrupted,
    report_failure,
    stop_all,
    supervise,
    wait_ready,
)
from hil.run.verdicts import write_run_verdicts
from hil.run.wire import WAIT_S as WIRE_WAIT_S
from hil.run.wire import WireTap, refuse_on_wire, tap_for
from hil.runfolder.layout import write_scenario
from hil.scenario.load import load_scenario
from hil.transport.guard import GuardedBus
from hil.transport.isolation import LISTEN_S, BusInUseError, listen
from hil.transport.spec import BusSpec, open_bus, require_shared_bus
from hil.transport.wakeup import listening, recorder_wake_ids

RECORDER_DRAIN_S = 10.0
"""How long the end of a run waits for the recorder to reach the last tick."""


# -- three node processes -------------------------------------------------------------------------
def node_command(
    role: str,
    spec: BusSpec,
    scenario_ref: str,
    overrides: Sequence[str],
    *,
    clock: Clock,
    seed: int,
    stats: Path,
    ready: Path,
    start: Path | None = None,
    run_id: int | None = None,
    log_ack: bool = False,
    authenticated: bool = True,
) -> list[str]:
    cmd = [sys.executable, "-m", "hil", "node", role, scenario_ref, *spec.to_cli_args()]
    cmd += [KEY_STDIN_FLAG] if authenticated else ["--no-auth"]  # the keys come on stdin
    if run_id is not None:
        cmd += ["--run-id", str(run_id)]
    cmd += [
        "--clock",
        clock,
        "--seed",
        str(seed),
        "--stats",
        str(stats),
        "--ready-file",
        str(ready),
    ]
    if start is not None:
        cmd += ["--start-file", str(start)]
    if log_ack:
        cmd += ["--log-ack"]
    if clock == Clock.REALTIME and role != "plant":  # the parent watches the plant's end itself
        cmd += ["--idle-timeout", str(SUPERVISED_IDLE_TIMEOUT_S)]
    cmd += ["--exit-with-parent"]
    for item in overrides:
        cmd += ["--set", item]
    return cmd


SUPERVISED_IDLE_TIMEOUT_S = 5.0
"""The realtime followers of a `hil run` wait this long for the next tick (a bench's: 1 s,
`hil.node.clock.IDLE_TIMEOUT_S`): the parent sees the plant end and ends them itself, and a
plant stalled for a second on a loaded host does not end the run."""


def run_processes(
    scenario_ref: str,
    overrides: Sequence[str],
    spec: BusSpec,
    run_dir: Path,
    *,
    clock: Clock,
    seed: int | None = None,
    out: TextIO | None = sys.stderr,
    start_timeout_s: float = 60.0,
    extra_env: dict[str, str] | None = None,
    node_args: dict[str, list[str]] | None = None,
    run_id: int | None = None,
    listen_s: float = LISTEN_S,
    auth: RunAuth | None = None,
    faults: Sequence[FaultSpec] = (),
) -> RunResult:
    """Start the three node processes on `spec`, record the bus, wait for the end, stop cleanly.

    First it listens for `listen_s` and refuses (`RunError`) a bus that carries another rig's
    traffic (`hil.transport.isolation.listen`). A child that exits with an error fails the run
    (`hil.run.supervise`: partial metrics.json, `RunError` naming the node); so does
    a follower that ends before the plant, and Ctrl-C. No child outlives this function.
    `run_id` is HIL_Tick's (drawn if None), given to every node. `node_args` adds arguments to
    a role's node (tests: ``{"ecu": ["--die-at-step", "150"]}``). `auth`: SecOC (default:
    fresh key and epoch; `hil.run.keys`). `faults` (after the scenario's) are given to every
    node (`hil.faults.process.ProcessFaults`).
    """
    auth = run_auth() if auth is None else auth
    require_shared_bus(spec, "a run of three node processes")
    protocol = Protocol()
    _refuse_busy_bus(spec, protocol, listen_s)
    run_id = new_run_id() if run_id is None else run_id
    scenario = load_scenario(scenario_ref, overrides)
    seed = scenario.run.seed if seed is None else seed
    plan = FaultPlan((*scenario.faults, *faults), seed, protocol)
    check_plant_faults(plan.specs, scenario.plant_params())  # before any node starts
    wire = _recorder_wire(scenario, plan, clock, auth.on)
    write_scenario(run_dir, scenario, seed)
    nodes_dir = run_dir / "nodes"
    nodes_dir.mkdir(parents=True, exist_ok=True)
    write_specs(run_dir, plan.specs)
    injected = ProcessFaults(plan, faults, nodes_dir)
    children: dict[str, subprocess.Popen[bytes]] = {}
    env = {**os.environ, **(extra_env or {})}
    total_steps = int(round(scenario.run.duration_s / STEP_S))
    with ExitStack() as stack:
        # first in, last out: written after every child has ended, with their CPU time
        stack.enter_context(record_provenance(run_dir, "processes", clock, spec, auth, protocol))
        recorder = _recorder(stack, spec, out, injected, run_dir, protocol, clock, auth, wire)
        stack.callback(stop_all, children)  # first on the way out: no child outlives the run
        try:
            # All three start at once (their start-ups overlap); the plant, which starts the
            # clock, waits for its start file, written once every node listens.
            go = nodes_dir / "plant.start"
            go.unlink(missing_ok=True)
            args = injected.args(ROLES_START_ORDER, node_args or {})
            commands = _node_commands(
                scenario_ref, overrides, spec, nodes_dir, clock, seed, run_id, args, auth.on
            )
            commands.update(injected.standby(commands))
            _start_nodes(
                stack, children, commands, nodes_dir, env, (auth, protocol), start_timeout_s
            )
            go.write_text("")
            start = time.monotonic()
            failure = supervise(children, recorder, total_steps, out, nodes_dir, injected.may_end())
            # The log is complete once the recorder has the plant's last tick (every node has
            # exited: nothing follows it); the run ends then.
            if failure is None:
                recorder.finished.wait(RECORDER_DRAIN_S)
            # the loop's time: from the plant's first tick (after its listen, `hil.node.join`)
            wall = time.monotonic() - (recorder.first_tick_at or start)
        except KeyboardInterrupt:
            raise RunInterrupted("interrupted (Ctrl-C or SIGTERM): every node stopped") from None
    write_run_verdicts(run_dir, protocol, auth)
    if failure is not None:  # every node stopped, their statistics written, the log closed
        raise report_failure(run_dir, failure)
    (run_dir / "run_status.json").write_text(json.dumps({"run_complete": True}) + "\n")
    return RunResult(run_dir, recorder.step + 1, recorder.frames, wall, _node_stats(nodes_dir))


def _recorder(
    stack: ExitStack,
    spec: BusSpec,
    out: TextIO | None,
    injected: ProcessFaults,
    run_dir: Path,
    protocol: Protocol,
    clock: Clock,
    auth: RunAuth,
    wire: WireTap | None,
) -> RunRecorder:
    """The run's recorder, its statistics and the faults' record written at the end; with a
    wire model its copy of the wire (`hil.run.wire`), whose figures go to ``wire.json``."""
    bus = stack.enter_context(closing_bus(_recorder_bus(spec, out, injected, auth.on, wire)))
    recorder = stack.enter_context(
        RunRecorder(
            bus,
            run_dir / "bus.log",
            protocol,
            lockstep=clock == Clock.LOCKSTEP,
            auth=auth.config(None, protocol),
            absent=injected.absent if injected.plan else None,
            wire=wire,
        )
    )
    if wire is not None:  # after the recorder has stopped (callbacks run last in, first out)
        stack.callback(lambda: wire.write(run_dir, (recorder.step + 1) * STEP_S))
    stack.callback(injected.write, run_dir)
    stack.callback(_write_recorder_stats, run_dir / "nodes", bus, recorder)
    return recorder


def _recorder_wire(scenario: Any, plan: FaultPlan, clock: Clock, authenticated: bool) -> Any:
    """The recorder's copy of the scenario's CAN wire model (`hil.run.wire`), or None."""
    wire = tap_for("recorder", scenario, plan, authenticated=authenticated, wait_s=WIRE_WAIT_S)
    if wire is not None:
        refuse_on_wire(plan, clock)
    return wire


def _node_commands(
    scenario_ref: str,
    overrides: Sequence[str],
    spec: BusSpec,
    nodes_dir: Path,
    clock: Clock,
    seed: int,
    run_id: int,
    node_args: dict[str, list[str]],
    authenticated: bool,
) -> dict[str, list[str]]:
    """The `hil node` command of each role; the plant waits for ``nodes/plant.start`` and, in
    lockstep, for the recorder's HIL_LogAck of each step."""
    return {
        role: node_command(
            role,
            spec,
            scenario_ref,
            overrides,
            clock=clock,
            seed=seed,
            stats=nodes_dir / f"{role}.json",
            ready=nodes_dir / f"{role}.ready",
            start=nodes_dir / "plant.start" if role == "plant" else None,
            run_id=run_id,
            log_ack=clock == Clock.LOCKSTEP and role == "plant",
            authenticated=authenticated,
        )
        + list(node_args.get(role, []))
        for role in ROLES_START_ORDER
    }


def _node_stats(nodes_dir: Path) -> dict[str, Any]:
    """The statistics every node wrote (nodes/<role>.json), by role."""
    paths = {role: nodes_dir / f"{role}.json" for role in ROLES_START_ORDER}
    return {role: json.loads(p.read_text()) for role, p in paths.items() if p.exists()}


def _refuse_busy_bus(spec: BusSpec, protocol: Protocol, listen_s: float) -> None:
    """`RunError` if `spec` carries another rig's traffic (`hil.transport.isolation.listen`)."""
    try:
        listen(spec, protocol, [r.upper() for r in ROLES_START_ORDER], listen_s)
    except BusInUseError as exc:
        raise RunError(str(exc)) from None


def _start_nodes(
    stack: ExitStack,
    children: dict[str, subprocess.Popen[bytes]],
    commands: dict[str, list[str]],
    nodes_dir: Path,
    env: dict[str, str],
    keys: tuple[RunAuth, Protocol],
    timeout_s: float,
) -> None:
    """Start every node (into `children`, their keys on stdin) and wait until each listens;
    a restarted node's fresh instance (``<role>.2``) holds the keys of its role."""
    auth, protocol = keys
    for name, cmd in commands.items():
        key_line = auth.line_for(name.partition(".")[0], protocol) if auth.on else None
        children[name] = _start_child(stack, cmd, nodes_dir / name, env, key_line)
    for name in commands:
        wait_ready(name, children[name], nodes_dir / f"{name}.ready", timeout_s, nodes_dir)


def _start_child(
    stack: ExitStack, cmd: list[str], base: Path, env: dict[str, str], key_line: bytes | None
) -> subprocess.Popen[bytes]:
    """Start one node process; its console goes to ``<base>.txt`` (``<base>.ready`` cleared);
    `key_line` (its keys) is written to its stdin, which is then closed."""
    base.with_suffix(".ready").unlink(missing_ok=True)
    console = stack.enter_context(open(base.with_suffix(".txt"), "wb"))  # noqa: SIM115
    stdin = subprocess.PIPE if key_line is not None else subprocess.DEVNULL
    child = subprocess.Popen(cmd, stdin=stdin, stdout=console, stderr=subprocess.STDOUT, env=env)
    if key_line is not None and child.stdin is not None:
        child.stdin.write(key_line)
        child.stdin.close()
    return child


def _recorder_bus(
    spec: BusSpec,
    out: TextIO | None,
    injected: ProcessFaults,
    authenticated: bool,
    wire: WireTap | None,
) -> GuardedBus:
    """The recorder's bus: survives any traffic (`hil.transport.guard`), logs error frames too."""

    def say(text: str) -> None:
        if out is not None:
            print(f"\nrecorder: {text}", file=out, flush=True)

    wake = recorder_wake_ids(injected.plan.protocol, authenticated)

    def opened() -> can.BusABC:  # every frame, its own too; read when one can complete a step
        return listening(open_bus(spec, echo=True), None, wake)

    if injected.plan.of(ATTACK):  # frames from outside: on the wire, so in the log
        return injected.recorder_bus(
            opened(), name=spec.describe(), reopen=opened, say=say, tap=wire
        )
    return GuardedBus(
        opened(), name=spec.describe(), reopen=opened, say=say, pass_error_frames=True
    )


def _write_recorder_stats(nodes_dir: Path, bus: GuardedBus, recorder: RunRecorder) -> None:
    recorder.stop()  # every frame written, the threads' CPU time known
    errors = {**bus.summary(), **{f"recorder {k}": n for k, n in recorder.errors.items()}}
    summary = {
        "role": "recorder",
        "frames": recorder.frames,
        "foreign_acks": recorder.foreign_acks,
        "forged_ticks": recorder.gate.forged,
        "rx_errors": errors,
        "cpu_s": recorder.cpu_s,
    }
    (nodes_dir / "recorder.json").write_text(json.dumps(summary, indent=2) + "\n")
