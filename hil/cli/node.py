"""`hil node`: one node (ecu, tcu or plant) in this process on any bus."""

from __future__ import annotations

import argparse
import sys

from hil.cli.common import (
    EXIT_OK,
    add_auth_arguments,
    add_bus_arguments,
    add_fault_argument,
    add_run_id_argument,
    add_scenario_arguments,
    load_scenario,
    number_in,
)
from hil.node.clock import DEFAULT_CLOCK, FOLLOWER_TIMEOUT_S, Clock
from hil.protocol.roles import Role

NAME = "node"
HELP = "run one node (ecu, tcu or plant) in this process on any bus"
EXAMPLES = """\
  hil node plant -i socketcan -c can0 --key-file key.hex --clock lockstep
  hil node ecu -i udp_multicast --bus-kwargs port=50000 --key-file key.hex
  hil node tcu -i slcan -c /dev/ttyACM0 -b 500000 --key-file key.hex --idle-timeout 2
"""
"""`hil node --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Run one node in this process, e.g. the ECU and plant on a PC against a TCU on a "
        "bench interface, or this TCU against a bench. realtime: own 10 ms task; lockstep: step on "
        "the plant's HIL_Tick (the plant is the master).",
    )
    p.add_argument("role", choices=[r.value for r in Role])
    add_scenario_arguments(p)
    add_bus_arguments(p)
    p.add_argument("--clock", choices=[c.value for c in Clock], default=DEFAULT_CLOCK.value)
    p.add_argument(
        "--stats", default=None, help="write the node's timing and receive statistics (JSON)"
    )
    add_run_id_argument(p)
    p.add_argument("--ready-file", default=None, help=argparse.SUPPRESS)
    p.add_argument("--start-file", default=None, help=argparse.SUPPRESS)
    p.add_argument("--exit-with-parent", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--die-at-step",
        type=int,
        default=None,
        metavar="K",
        help="test hook: the node fails (exit code 3) once it reaches step K, as a crashing node "
        "would; its statistics are still written",
    )
    p.add_argument(
        "--log-ack",
        action="store_true",
        help="lockstep plant: wait for the recorder's HIL_LogAck of each step before the next tick",
    )
    add_fault_argument(p)
    p.add_argument("--faults-file", default=None, help="write the faults' events here (JSON lines)")
    p.add_argument("--fault-instance", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument(
        "--reply-timeout",
        type=number_in(0.01, 3600.0),
        default=2.0,
        metavar="S",
        help="lockstep plant: advance after S seconds without a reply (default 2)",
    )
    add_auth_arguments(p)
    p.add_argument("--key-stdin", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--idle-timeout",
        type=number_in(0.1, 86_400.0),
        default=None,
        metavar="S",
        help="followers: end S seconds after the last authentic tick of the run they joined, "
        "non-zero without its end-of-run tick (default: 1 realtime, 30 lockstep); a follower "
        "that has joined no run waits",
    )
    p.add_argument(
        "--follower-timeout",
        type=number_in(0.1, 86_400.0),
        default=FOLLOWER_TIMEOUT_S,
        metavar="S",
        help="lockstep plant: fail, naming it, when a follower has not replied for S seconds "
        f"(default {FOLLOWER_TIMEOUT_S:g}; a follower a fault keeps down is not waited for)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from hil.run.keys import node_auth
    from hil.run.node_main import run_node
    from hil.transport.spec import spec_from_args

    scenario = load_scenario(args)
    auth = node_auth(
        no_auth=args.no_auth,
        key_file=args.key_file,
        key_stdin=args.key_stdin,
        stdin=sys.stdin,
        role=args.role,
    )
    spec = spec_from_args(args)
    print(f"{args.role.upper()}: bus: {spec.describe()}", file=sys.stderr, flush=True)
    summary = _run(args, scenario, spec, run_node, auth)  # NodeDied: exit 3 (hil.errors)
    print(
        f"{args.role.upper()}: {summary['steps']} steps, {summary['deadline_misses']} deadline misses, "
        f"{sum(summary['rx_rejected'].values())} frames rejected",
        file=sys.stderr,
    )
    return EXIT_OK


#: Exit code of a node that died on purpose (--die-at-step).
EXIT_DIED = 3


def _run(args: argparse.Namespace, scenario, spec, run_node, auth) -> dict:  # noqa: ANN001
    return run_node(
        args.role,
        spec,
        scenario,
        clock=args.clock,
        seed=args.seed,
        stats_path=args.stats,
        ready_path=args.ready_file,
        start_path=args.start_file,
        exit_with_parent=args.exit_with_parent,
        idle_timeout_s=args.idle_timeout,  # None: the clock's default (`run_node`)
        follower_timeout_s=args.follower_timeout,
        die_at_step=args.die_at_step,
        run_id=args.run_id,
        log_ack=args.log_ack,
        auth=auth,
        reply_timeout_s=args.reply_timeout,
        faults=args.faults,
        fault_instance=args.fault_instance,
        faults_path=args.faults_file,
    )
