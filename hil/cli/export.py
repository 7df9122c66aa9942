"""`hil export`: the protocol and the runs in the toolchain's own formats (``arxml``, ``mf4``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import EXIT_OK, CliError, add_dbc_argument

NAME = "export"
HELP = "write the protocol as AUTOSAR ARXML, a run as MF4 of physical signals"
EXAMPLES = """\
  hil export arxml                                     # clutch_hil.arxml from the packaged DBC
  hil export arxml --out bench/protocol.arxml
  hil export mf4 runs/launch_flat-1                    # runs/launch_flat-1/signals.mf4
"""
"""`hil export --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Write the protocol in the automotive toolchain's formats.",
    )
    kinds = p.add_subparsers(dest="kind", metavar="FORMAT", required=True)
    arxml = kinds.add_parser(
        "arxml",
        help="the DBC as AUTOSAR 4 ARXML, E2E and SecOC included",
        description="The DBC as AUTOSAR 4 ARXML (System Template): frames, PDUs, signals with "
        "their scaling, ranges, value tables and units, cycle times, senders and receivers, the "
        "E2E protection (PROFILE_01, data ids) and the SecOC secured I-PDUs (authentication and "
        "freshness lengths, data ids). Signals are named <Message>_<Signal> (AUTOSAR's signal "
        "namespace is one); hil.protocol.arxml.load_arxml maps them back.",
    )
    add_dbc_argument(arxml)
    arxml.add_argument(
        "--out", default="clutch_hil.arxml", metavar="FILE", help="default: clutch_hil.arxml"
    )
    mf4 = kinds.add_parser(
        "mf4",
        help="a run folder as ASAM MDF 4 of physical signals (asammdf, CANape)",
        description="A run folder's bus.log decoded, as ASAM MDF 4 (hil.analysis.mf4): a channel "
        "group per message with a channel <Message>.<Signal> per signal (physical value, unit, "
        "value table as text), <Message>.SecOC (the frame's SecOC verdict), and the groups "
        "SecOC_rejected (frames judged forged or stale) and Faults (the fault record). Needs "
        "pip install 'clutch-hil[mf4]'.",
    )
    mf4.add_argument("run", metavar="RUN", help="a run folder (its bus.log)")
    mf4.add_argument("--out", default=None, metavar="FILE", help="default: RUN/signals.mf4")
    return p


def run(args: argparse.Namespace) -> int:
    if args.kind == "mf4":
        return _mf4(args)
    from hil.protocol.arxml import export_arxml
    from hil.protocol.dbc import default_dbc_path, load_database

    # any DBC (an older protocol's, a bench's own): the cantools database, not the rig's binding
    database = load_database(Path(args.dbc) if args.dbc else default_dbc_path())
    out = Path(args.out)
    if out.is_dir():
        raise CliError(f"--out {out}: a folder; give a file name")
    try:
        path = export_arxml(database, out)
    except OSError as exc:
        raise CliError(f"--out {out}: {exc.strerror or exc}") from None
    version = database.version or "no VERSION"
    print(f"arxml: {path} ({version}, {len(database.messages)} frames)", file=sys.stderr)
    return EXIT_OK


def _mf4(args: argparse.Namespace) -> int:
    from hil.analysis.mf4 import Mf4Missing, export_mf4

    run_dir = Path(args.run)
    if not (run_dir / "bus.log").is_file():
        raise CliError(f"{run_dir}: no bus.log (not a run folder?)")
    if args.out is not None and Path(args.out).is_dir():
        raise CliError(f"--out {args.out}: a folder; give a file name")
    try:
        path = export_mf4(run_dir, args.out)
    except Mf4Missing as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        where = args.out if args.out is not None else run_dir
        raise CliError(f"{where}: {exc.strerror or exc}") from None
    print(f"mf4: {path}", file=sys.stderr)
    return EXIT_OK
