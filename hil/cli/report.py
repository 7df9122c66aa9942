"""`hil report`: (re)write metrics.json and the figures of a run folder from its bus.log."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import (
    EXIT_OK,
    EXIT_PROBLEMS,
    CliError,
    add_figures_argument,
    log_incomplete,
)

NAME = "report"
HELP = "(re)write metrics.json and figures of a run folder from its bus.log"
EXAMPLES = """\
  hil report runs/launch_flat-1                        # metrics.json and the figures again
  hil report runs/launch_flat-1 --no-figures
"""
"""`hil report --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Decode the run folder's bus.log with the DBC and write metrics.json and the figures.",
    )
    p.add_argument("run_dir")
    add_figures_argument(p)
    return p


def run(args: argparse.Namespace) -> int:
    from hil.run.console import print_report

    run_dir = Path(args.run_dir)
    if not (run_dir / "bus.log").is_file():
        raise CliError(f"{run_dir}: no bus.log (not a run folder?)")
    metrics = print_report(run_dir, figures=args.figures)
    if log_incomplete(metrics, "hil report"):
        return EXIT_PROBLEMS
    from hil.analysis.report import is_rig_run

    if not is_rig_run(run_dir):
        print(
            f"hil report: {run_dir}: not a rig run (no scenario.json: a recording of another "
            "tool, e.g. hil monitor): its end and its steps are not checked",
            file=sys.stderr,
        )
        return EXIT_PROBLEMS
    return EXIT_OK
