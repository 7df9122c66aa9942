"""`hil sim`: the three nodes in one process on an in-process bus, stepped in lockstep order."""

from __future__ import annotations

import argparse
import sys

from hil.cli.common import (
    EXIT_OK,
    add_auth_arguments,
    add_fault_argument,
    add_figures_argument,
    add_out_argument,
    add_run_id_argument,
    add_scenario_arguments,
    load_scenario,
    print_report,
    run_auth_of,
    run_dir,
)
from hil.errors import RunFailure

NAME = "sim"
HELP = "run a scenario in one process (in-process bus, stepped in order)"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="The same three nodes in one process on a copy-free in-process bus, stepped in "
        "lockstep order: the reference run and the fast path for sweeps.",
    )
    add_scenario_arguments(p)
    add_run_id_argument(p)
    add_auth_arguments(p)
    add_fault_argument(p)
    add_out_argument(p)
    add_figures_argument(p)
    return p


def run(args: argparse.Namespace) -> int:
    from firmware_sim.timebase import STEP_S
    from hil.run.progress import ProgressLine
    from hil.run.sim import simulate

    scenario = load_scenario(args)
    auth = run_auth_of(args)
    folder = run_dir(args, scenario.name)
    print(f"sim: {scenario.name}, in-process bus, folder {folder}", file=sys.stderr)
    line = ProgressLine(sys.stderr)
    try:
        result = simulate(
            scenario,
            folder,
            seed=args.seed,
            run_id=args.run_id,
            auth=auth,
            faults=args.faults,
            progress=lambda k, n: line.update(f"  t = {k * STEP_S:6.2f} / {n * STEP_S:.2f} s"),
        )
    except RunFailure:  # a node stopped the run (hil.cli prints it): end the progress line
        line.done("")
        raise
    line.done(f"  t = {result.steps * STEP_S:6.2f} s simulated: done")
    print(
        f"  {result.steps} steps in {result.wall_s:.1f} s wall: {result.realtime_factor:.1f}x real time"
    )
    print_report(folder, figures=args.figures)
    return EXIT_OK
