"""`hil export`: the protocol and the runs in the toolchain's own formats (``arxml``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import EXIT_OK, CliError, add_dbc_argument

NAME = "export"
HELP = "write the protocol as AUTOSAR ARXML"

EXAMPLES = """examples:
  hil export arxml                          # clutch_hil.arxml from the packaged DBC
  hil export arxml --out bench/protocol.arxml
  python -c "import cantools; print(cantools.database.load_file('clutch_hil.arxml'))"
"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Write the protocol in the automotive toolchain's formats.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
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
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_dbc_argument(arxml)
    arxml.add_argument(
        "--out", default="clutch_hil.arxml", metavar="FILE", help="default: clutch_hil.arxml"
    )
    return p


def run(args: argparse.Namespace) -> int:
    from hil.protocol import Protocol
    from hil.protocol.arxml import export_arxml

    protocol = Protocol(args.dbc)
    out = Path(args.out)
    if out.is_dir():
        raise CliError(f"--out {out}: a folder; give a file name")
    try:
        path = export_arxml(protocol.database, out)
    except OSError as exc:
        raise CliError(f"--out {out}: {exc.strerror or exc}") from None
    print(
        f"arxml: {path} ({protocol.version}, {len(protocol.database.messages)} frames)",
        file=sys.stderr,
    )
    return EXIT_OK
