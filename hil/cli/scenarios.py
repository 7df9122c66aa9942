"""`hil scenarios`: list the shipped scenarios with their descriptions."""

from __future__ import annotations

import argparse

from hil.cli.common import EXIT_OK

NAME = "scenarios"
HELP = "list the shipped scenarios"
EXAMPLES = """\
  hil scenarios                                        # the shipped scenarios, one a line
  hil sim launch_uphill                                # run one of them
"""
"""`hil scenarios --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    return subparsers.add_parser(NAME, help=HELP, description="List the shipped scenarios.")


def run(args: argparse.Namespace) -> int:
    from hil.scenario.load import list_scenarios, load_scenario

    for name in list_scenarios():
        print(f"{name:<20} {load_scenario(name).description}")
    return EXIT_OK
