"""`hil run`: ECU, TCU and plant as three processes on one bus, recorded into a run folder."""

from __future__ import annotations

import argparse
import sys

from hil.cli.common import (
    EXIT_OK,
    EXIT_PROBLEMS,
    add_bus_arguments,
    add_out_argument,
    add_scenario_arguments,
    load_scenario,
    log_incomplete,
    print_report,
    run_dir,
)

NAME = "run"
HELP = "run a scenario: ECU, TCU and plant as three processes on one bus"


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
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    add_out_argument(p)
    return p


def run(args: argparse.Namespace) -> int:
    from hil.bus import require_shared_bus, spec_from_args
    from hil.run import RunError, run_processes

    scenario = load_scenario(args)
    spec = require_shared_bus(spec_from_args(args), "hil run")
    folder = run_dir(args, scenario.name)
    print(f"bus: {spec.describe()}", file=sys.stderr)
    print(f"run: {scenario.name}, clock {args.clock}, folder {folder}", file=sys.stderr)
    try:
        result = run_processes(
            args.scenario, args.overrides, spec, folder, clock=args.clock, seed=args.seed
        )
    except RunError as exc:
        print(f"hil run: error: {exc}", file=sys.stderr)
        return EXIT_PROBLEMS
    print(
        f"  {result.steps} steps in {result.wall_s:.1f} s wall: "
        f"{result.realtime_factor:.1f}x real time ({args.clock}, 3 processes)"
    )
    metrics = print_report(folder)
    return EXIT_PROBLEMS if log_incomplete(metrics, "hil run") else EXIT_OK
