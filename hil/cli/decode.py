"""`hil decode`: decode a recorded log with the DBC, checking every frame like a receiver."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from hil.cli.common import EXIT_OK, EXIT_PROBLEMS, CliError, add_dbc_argument, message_names

NAME = "decode"


def _verdicts(args: argparse.Namespace, log: Path, protocol) -> Sequence[str] | None:  # noqa: ANN001
    """The SecOC verdict of every frame with ``--key-file`` (None without)."""
    if args.key_file is None:
        return None
    from hil.analysis.auth_verdicts import verify_log
    from hil.protocol.secoc import AuthConfig, read_key_file

    key = read_key_file(args.key_file)
    return verify_log(log, protocol, AuthConfig.from_master(key))


def _log_and_protocol(args: argparse.Namespace):  # noqa: ANN202  (hil.protocol: a late import)
    """The log to decode (a run folder's bus.log) and its protocol: ``--dbc``, else the run
    folder's copy of its DBC (`hil.runfolder.dbc`), else the packaged DBC."""
    from hil.protocol import Protocol
    from hil.runfolder.dbc import folder_dbc

    log = Path(args.log)
    if log.is_dir():
        if not (log / "bus.log").is_file():
            raise CliError(f"{log}: no bus.log (not a run folder?)")
        log = log / "bus.log"
    copy = folder_dbc(log) if args.dbc is None else None
    if copy is None:
        return log, Protocol(args.dbc)
    protocol = Protocol(copy, lenient=True)
    print(f"{log}: decoded with the run folder's DBC {copy} ({protocol.version})", file=sys.stderr)
    return log, protocol


HELP = "decode a recorded log with the DBC"
EXAMPLES = """\
  hil decode runs/launch_flat-1                       # a run folder's bus.log, with its DBC
  hil decode bus.log --format csv > bus.csv            # one row per signal
  hil decode bus.blf --format jsonl --messages TCU_ClutchCmd 0x0C0
  hil decode runs/launch_flat-1 --key-file key.hex     # verify the MACs and freshness too
"""
"""`hil decode --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Decode any python-can-readable log (.log candump, .asc, .blf, .trc, ...) with the "
        "DBC. Every frame is checked like a receiver would (length, CRC, alive counter, ranges); bad "
        "frames and lines are reported on stderr and counted. Exit status: 0 all good, 1 problems "
        "found, 2 unreadable file.",
    )
    p.add_argument(
        "log",
        help="the log file, or a run folder (its bus.log); a run folder's own DBC "
        "(clutch_hil.dbc in it) decodes its log unless --dbc is given",
    )
    p.add_argument("--format", choices=("table", "csv", "jsonl"), default="table")
    p.add_argument(
        "--messages", nargs="+", metavar="NAME|ID", help="only these messages (names or ids)"
    )
    add_dbc_argument(p)
    p.add_argument(
        "--key-file",
        default=None,
        metavar="FILE",
        help="verify the SecOC MACs and freshness with the run's master key (32 hex digits, "
        "chmod 600): forged frames count as 'failed MAC', replayed ones as 'stale'",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from hil.analysis.decode import FrameFormatter, decode_log

    log, protocol = _log_and_protocol(args)
    names = message_names(protocol, args.messages)
    formatter = FrameFormatter(protocol, args.format, sys.stdout)

    def problem(p):  # noqa: ANN001
        print(f"{log}: {p.where}: {p.detail}", file=sys.stderr)

    verdicts = _verdicts(args, log, protocol)
    summary = decode_log(
        log,
        protocol,
        messages=names,
        on_frame=formatter,
        on_problem=problem,
        verdicts=verdicts,
    )
    print(f"{log}: {summary.text()}", file=sys.stderr)
    if verdicts is None:
        print(f"{log}: SecOC MACs not verified (no --key-file)", file=sys.stderr)
    else:
        counts = ", ".join(f"{n} {v}" for v, n in sorted(Counter(verdicts).items()))
        if "authentic" not in verdicts and "failed MAC" in verdicts:
            print(
                f"{log}: no frame is authentic with {args.key_file}: another run's key, "
                "or a log of a --no-auth run (no MACs)",
                file=sys.stderr,
            )
        print(f"{log}: SecOC verified: {counts}", file=sys.stderr)
    return EXIT_PROBLEMS if summary.problems else EXIT_OK
