"""`hil monitor`: receive, check, decode and print live bus traffic, optionally recording it."""

from __future__ import annotations

import argparse
import sys

from hil.cli.common import (
    EXIT_OK,
    EXIT_PROBLEMS,
    add_bus_arguments,
    add_dbc_argument,
    message_names,
    number_in,
)

NAME = "monitor"
HELP = "decode live bus traffic (and record it)"
EXAMPLES = """\
  hil monitor                                          # the default bus, decoded live
  hil monitor -i socketcan -c can0 --log bench.log --duration 60
  hil monitor -i pcan -c PCAN_USBBUS1 -b 500000 --messages TCU_ClutchCmd
"""
"""`hil monitor --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Receive frames from a bus, check and decode them with the DBC, print them and "
        "optionally record every frame to a log.",
    )
    add_bus_arguments(p)
    p.add_argument(
        "--duration",
        type=number_in(0.001, 1e7),
        default=None,
        metavar="S",
        help="stop after S seconds",
    )
    p.add_argument(
        "--count",
        type=number_in(1, 1e12, integer=True),
        default=None,
        metavar="N",
        help="stop after N frames",
    )
    p.add_argument(
        "--log", default=None, help="record every frame to this log (.log, .asc, .blf, ...)"
    )
    p.add_argument("--messages", nargs="+", metavar="NAME|ID", help="only print these messages")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    add_dbc_argument(p)
    return p


def run(args: argparse.Namespace) -> int:
    from hil.protocol import Protocol
    from hil.run.monitor import monitor
    from hil.transport.spec import spec_from_args

    protocol = Protocol(args.dbc)
    spec = spec_from_args(args)
    print(f"bus: {spec.describe()}", file=sys.stderr)
    stats = monitor(
        spec,
        protocol,
        duration_s=args.duration,
        max_frames=args.count,
        log_path=args.log,
        messages=message_names(protocol, args.messages),
        out=sys.stdout if not args.quiet else None,
    )
    print(
        "SecOC MACs not verified (hil monitor checks E2E only; hil decode --key-file on the "
        "--log verifies them)",
        file=sys.stderr,
    )
    print(stats.text(), file=sys.stderr)
    return EXIT_PROBLEMS if stats.rejected_total or stats.lost else EXIT_OK
