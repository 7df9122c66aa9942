"""`hil sim`: the three nodes in one process on an in-process bus, stepped in lockstep order."""

from __future__ import annotations

import argparse

from hil.cli.common import (
    EXIT_OK,
    add_auth_arguments,
    add_fault_argument,
    add_figures_argument,
    add_out_argument,
    add_run_id_argument,
    add_scenario_arguments,
    load_scenario,
    run_auth_of,
    run_dir,
)

NAME = "sim"
HELP = "run a scenario in one process (in-process bus, stepped in order)"
EXAMPLES = """\
  hil sim                                              # launch_flat, seed 1: runs/<folder>
  hil sim launch_uphill --seed 3 --set vehicle.mass_kg=1800 --no-figures
  hil sim --wire can500k --fault flood:id=0x050,rate_hz=4000,start_s=2.5,duration_s=1.0
  hil sim --fault drop:target=tcu,rate=0.2 --out runs/drop
"""
"""`hil sim --help`'s examples (`hil.cli.build_parser`)."""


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
    from hil.run.console import sim_and_report

    scenario = load_scenario(args)
    auth = run_auth_of(args)  # a bad key file refused before any run folder is made
    sim_and_report(
        scenario,
        run_dir(args, scenario.name),
        seed=args.seed,
        run_id=args.run_id,
        auth=auth,
        faults=args.faults,
        figures=args.figures,
    )
    return EXIT_OK
