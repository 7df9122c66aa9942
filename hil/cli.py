"""The `hil` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hil import __version__
from hil.bus import BusConfigError, add_bus_arguments, spec_from_args
from hil.protocol import DbcError, Protocol

EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE = 0, 1, 2


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def _add_dbc_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dbc", default=None, help="DBC file (default: the packaged dbc/clutch_hil.dbc)"
    )


def _cmd_decode(args: argparse.Namespace) -> int:
    from hil.decode import FrameFormatter, LogReadError, decode_log

    protocol = Protocol(args.dbc)
    names = _message_names(protocol, args.messages)
    formatter = FrameFormatter(protocol, args.format, sys.stdout)

    def problem(p):  # noqa: ANN001
        print(f"{args.log}: {p.where}: {p.detail}", file=sys.stderr)

    try:
        summary = decode_log(
            args.log, protocol, messages=names, on_frame=formatter, on_problem=problem
        )
    except LogReadError as exc:
        raise CliError(str(exc)) from None
    print(f"{args.log}: {summary.text()}", file=sys.stderr)
    return EXIT_PROBLEMS if summary.problems else EXIT_OK


def _message_names(protocol: Protocol, items: Sequence[str] | None) -> list[str] | None:
    if not items:
        return None
    names = []
    for item in (part for chunk in items for part in chunk.split(",") if part):
        if item in protocol.specs:
            names.append(item)
            continue
        try:
            spec = protocol.spec_by_id(int(item, 16 if item.lower().startswith("0x") else 10))
        except ValueError:
            spec = None
        if spec is None:
            raise CliError(f"--messages: {item!r} is neither a message name nor an id of the DBC")
        names.append(spec.name)
    return names


def _cmd_monitor(args: argparse.Namespace) -> int:
    from hil.monitor import monitor

    protocol = Protocol(args.dbc)
    spec = spec_from_args(args)
    print(f"bus: {spec.describe()}", file=sys.stderr)
    stats = monitor(
        spec,
        protocol,
        duration_s=args.duration,
        max_frames=args.count,
        log_path=args.log,
        messages=_message_names(protocol, args.messages),
        out=sys.stdout if not args.quiet else None,
    )
    print(stats.text(), file=sys.stderr)
    return EXIT_PROBLEMS if stats.rejected_total else EXIT_OK


def _cmd_selftest(args: argparse.Namespace) -> int:
    from hil.monitor import selftest

    protocol = Protocol(args.dbc)
    spec = spec_from_args(args)
    print(f"bus: {spec.describe()}", file=sys.stderr)
    result = selftest(spec, protocol, cycles=args.cycles, log_path=args.log)
    print(result.text())
    return EXIT_OK if result.ok else EXIT_PROBLEMS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="clutch-hil: CAN-bus HIL emulator for AMT dry-clutch launch control.",
    )
    parser.add_argument("--version", action="version", version=f"clutch-hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "decode",
        help="decode a recorded log with the DBC",
        description="Decode any python-can-readable log (.log candump, .asc, .blf, .trc, ...) with the "
        "DBC. Every frame is checked like a receiver would (length, CRC, alive counter, ranges); bad "
        "frames and lines are reported on stderr and counted. Exit status: 0 all good, 1 problems "
        "found, 2 unreadable file.",
    )
    p.add_argument("log", help="the log file")
    p.add_argument("--format", choices=("table", "csv", "jsonl"), default="table")
    p.add_argument(
        "--messages", nargs="+", metavar="NAME|ID", help="only these messages (names or ids)"
    )
    _add_dbc_argument(p)
    p.set_defaults(func=_cmd_decode)

    p = sub.add_parser(
        "monitor",
        help="decode live bus traffic (and record it)",
        description="Receive frames from a bus, check and decode them with the DBC, print them and "
        "optionally record every frame to a log.",
    )
    add_bus_arguments(p)
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--count", type=int, default=None, metavar="N", help="stop after N frames")
    p.add_argument(
        "--log", default=None, help="record every frame to this log (.log, .asc, .blf, ...)"
    )
    p.add_argument("--messages", nargs="+", metavar="NAME|ID", help="only print these messages")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    _add_dbc_argument(p)
    p.set_defaults(func=_cmd_monitor)

    p = sub.add_parser(
        "selftest",
        help="check that a bus carries the protocol between two processes",
        description="Start a receiving process on the bus, send every message of the DBC from this "
        "process for a number of cycles, and report what the receiver accepted, rejected and lost.",
    )
    add_bus_arguments(p)
    p.add_argument(
        "--cycles", type=int, default=20, help="cycles of the whole message set (default 20)"
    )
    p.add_argument("--log", default=None, help="where the receiver records the traffic")
    _add_dbc_argument(p)
    p.set_defaults(func=_cmd_selftest)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (CliError, BusConfigError, DbcError) as exc:
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
