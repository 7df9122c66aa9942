"""`hil campaign`: a matrix of runs on Dask distributed (a LocalCluster, or a cluster)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import EXIT_OK, EXIT_PROBLEMS, number_in

NAME = "campaign"
HELP = "run a matrix of scenarios x faults x seeds x overrides on Dask (resumable)"
EXAMPLES = """\
  hil campaign faults --workers 2                      # every fault kind on launch_flat
  hil campaign robustness --group mass_flat --out runs/robust
  hil campaign my_matrix.toml --scheduler tcp://127.0.0.1:8786
"""
"""`hil campaign --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from hil.data import CAMPAIGNS, shipped_names

    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Run every cell of a campaign matrix (a TOML file) as a full run in a folder "
        "of its own under --out, on an embedded Dask LocalCluster of process workers or a "
        "cluster (--scheduler); check each cell against the matrix's criteria and write "
        "campaign.json, campaign.md, junit.xml and campaign.png. A hil sim cell runs in its "
        "worker's process (the imports and the DBC once per worker), a lockstep or realtime "
        "one as a subprocess; a cell over its wall-time limit fails with 'timeout' (an "
        "in-process one kills its worker, which is replaced). Cells finished by an earlier "
        "attempt in the same --out are not run again. Exit 1 if a cell failed.",
    )
    p.add_argument(
        "matrix",
        metavar="MATRIX",
        help=f"a shipped matrix ({', '.join(shipped_names(CAMPAIGNS))}) or a TOML path",
    )
    p.add_argument(
        "--workers",
        type=number_in(1, 64, integer=True),
        default=2,
        metavar="N",
        help="process workers of the embedded LocalCluster (default 2; one run each at a time)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786, instead of the LocalCluster "
        "(its workers need clutch-hil installed and --out on a shared file system)",
    )
    p.add_argument(
        "--group",
        dest="groups",
        action="append",
        default=[],
        metavar="NAME",
        help="run only this group of the matrix (repeatable)",
    )
    p.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="campaign folder (default runs/campaign_<MATRIX>); a second run resumes in it",
    )
    p.add_argument(
        "--dashboard",
        action="store_true",
        help="serve the embedded cluster's Dask dashboard on a loopback port (printed; within "
        "--ports); needs the dask extra (bokeh)",
    )
    p.add_argument(
        "--cell-figures",
        action="store_true",
        help="write each cell's figures (PNG) in its folder too (default: metrics.json only; "
        "the campaign's own figure and tables either way)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from hil.campaign.errors import MatrixError
    from hil.campaign.matrix import load_matrix
    from hil.campaign.outputs import write_outputs
    from hil.campaign.runner import run_campaign

    if args.dashboard:
        from hil.campaign.runner import require_dashboard

        require_dashboard()
    matrix = load_matrix(args.matrix)
    if args.groups:
        unknown = sorted(set(args.groups) - {g.name for g in matrix.groups})
        if unknown:
            raise MatrixError(
                f"--group {unknown}: not in {matrix.name} ({[g.name for g in matrix.groups]})"
            )
        matrix = replace(matrix, groups=tuple(g for g in matrix.groups if g.name in args.groups))
    out = _campaign_folder(Path(args.out or f"runs/campaign_{matrix.name}"))
    result = run_campaign(
        matrix,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        log=sys.stderr,
        cell_figures=args.cell_figures,
        dashboard=args.dashboard,
    )
    paths = write_outputs(result)
    passed = len(result.cells) - len(result.failed)
    print(
        f"campaign {matrix.name}: {passed}/{len(result.cells)} cells passed, "
        f"{len(result.failed)} failed, {result.wall_s:.0f} s wall"
    )
    for cell in result.failed:
        print(f"  FAIL {cell['id']}: {cell['reason']}")
    for path in paths:
        print(f"{path.suffix[1:]}: {path}")
    return EXIT_PROBLEMS if result.failed else EXIT_OK


def _campaign_folder(out: Path) -> Path:
    """`out`, made and written to once before any cell runs: a file, or a folder that cannot be
    made or written, is a usage error naming it."""
    import tempfile

    from hil.errors import UsageError

    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: not a folder (a campaign writes a folder of cells)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise UsageError(
            f"--out {out}: cannot make or write the campaign folder: {exc.strerror or exc}"
        ) from None
    return out
