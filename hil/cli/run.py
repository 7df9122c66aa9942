"""`hil run`: ECU, TCU and plant as three processes on one bus, recorded into a run folder."""

from __future__ import annotations

import argparse
import sys

from hil.cli.common import (
    EXIT_OK,
    EXIT_PROBLEMS,
    add_auth_arguments,
    add_bus_arguments,
    add_fault_argument,
    add_figures_argument,
    add_out_argument,
    add_run_id_argument,
    add_scenario_arguments,
    load_scenario,
    log_incomplete,
    number_in,
    run_auth_of,
    run_dir,
)
from hil.node.clock import DEFAULT_CLOCK, Clock

NAME = "run"
HELP = "run a scenario: ECU, TCU and plant as three processes on one bus"
EXAMPLES = """\
  hil run                                              # launch_flat, realtime, a private bus
  hil run launch_uphill --clock lockstep --seed 3
  hil run --clock lockstep --wire can500k --fault flood:id=0x050,rate_hz=1000,start_s=2.5
  hil run -i socketcan -c vcan0 --set road.grade_pct=8
"""
"""`hil run --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Start the three node processes on one bus (default: vcan0 if it exists, else the "
        "host-local bus), record the bus, wait for the scenario to end, stop every node, and write a "
        "run folder with bus.log, metrics.json, node statistics and figures.",
    )
    add_scenario_arguments(p)
    add_bus_arguments(p)
    p.add_argument("--clock", choices=[c.value for c in Clock], default=DEFAULT_CLOCK.value)
    add_run_id_argument(p)
    add_auth_arguments(p)
    p.add_argument(
        "--listen",
        type=number_in(0.0, 60.0),
        default=None,
        metavar="S",
        help="listen S seconds before starting and refuse a bus that carries another rig's "
        "traffic (default hil.transport.isolation.LISTEN_S, 0.3 s; 0: do not listen)",
    )
    add_fault_argument(p)
    add_out_argument(p)
    add_figures_argument(p)
    return p


def run(args: argparse.Namespace) -> int:
    from hil.run.console import print_report
    from hil.run.processes import run_processes
    from hil.transport.isolation import LISTEN_S, private_bus
    from hil.transport.spec import require_shared_bus, spec_from_args

    scenario = load_scenario(args)
    auth = run_auth_of(args)
    given = any(getattr(args, k, None) for k in ("interface", "channel", "bus_kwargs"))
    spec = private_bus(require_shared_bus(spec_from_args(args), "hil run"), given)
    folder = run_dir(args, scenario.name)
    print(f"bus: {spec.describe()}", file=sys.stderr)
    print(f"run: {scenario.name}, clock {args.clock}, folder {folder}", file=sys.stderr)
    result = run_processes(
        args.scenario,
        args.overrides,
        spec,
        folder,
        clock=args.clock,
        seed=args.seed,
        run_id=args.run_id,
        auth=auth,
        listen_s=LISTEN_S if args.listen is None else args.listen,
        faults=args.faults,
    )
    print(
        f"  {result.steps} steps in {result.wall_s:.1f} s wall: "
        f"{result.realtime_factor:.1f}x real time ({args.clock}, 3 processes)"
    )
    metrics = print_report(folder, figures=args.figures)
    return EXIT_PROBLEMS if log_incomplete(metrics, "hil run") else EXIT_OK
