"""`hil selftest`: check that a bus carries the protocol between two processes."""

from __future__ import annotations

import argparse
import sys

from hil.cli.common import (
    EXIT_OK,
    EXIT_PROBLEMS,
    add_bus_arguments,
    add_dbc_argument,
    number_in,
)

NAME = "selftest"
HELP = "check that a bus carries the protocol between two processes"
EXAMPLES = """\
  hil selftest                                         # every message through the default bus
  hil selftest -i socketcan -c vcan0 --cycles 20
"""
"""`hil selftest --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Start a receiving process on the bus, send every message of the DBC from this "
        "process for a number of cycles, and report what the receiver accepted, rejected and lost.",
    )
    add_bus_arguments(p)
    p.add_argument(
        "--cycles",
        type=number_in(1, 100_000, integer=True),
        default=20,
        help="cycles of the whole message set (default 20)",
    )
    p.add_argument("--log", default=None, help="where the receiver records the traffic")
    add_dbc_argument(p)
    return p


def run(args: argparse.Namespace) -> int:
    from hil.protocol import Protocol
    from hil.run.monitor import selftest
    from hil.transport.spec import require_shared_bus, spec_from_args

    protocol = Protocol(args.dbc)
    spec = require_shared_bus(spec_from_args(args), "hil selftest")  # the receiver is a process
    print(f"bus: {spec.describe()}", file=sys.stderr)
    result = selftest(spec, protocol, cycles=args.cycles, log_path=args.log)
    print(result.text())
    return EXIT_OK if result.ok else EXIT_PROBLEMS
