"""`hil reproduce`: regenerate the paper's results into a folder (`hil.paper.reproduce`)."""

from __future__ import annotations

import argparse

from hil.cli.common import EXIT_OK, EXIT_PROBLEMS, CliError

NAME = "reproduce"
HELP = "regenerate the paper's results (Figs. 1-3, 5-6 and a comparison table) into a folder"
EXAMPLES = """\
  hil reproduce                                        # the paper's figures and results.md
  hil reproduce --trials 20 --seed 2 --skip-closed-loop --out paper/quick
"""
"""`hil reproduce --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Seeded kiss-point identification batches with the paper's noise levels "
        "(the firmware's trust region and Algorithm 1 as written vs Levenberg-Marquardt, "
        "worst-case starts, Figs. 1-3), a closed-loop "
        "launch_flat run (Figs. 5-6), and results.md / results.json comparing them with the "
        "paper's statements. Exit status 1 when the closed-loop run failed.",
    )
    p.add_argument(
        "--out", default="reproduce", metavar="DIR", help="output folder (default: reproduce/)"
    )
    p.add_argument(
        "--trials",
        type=int,
        default=50,
        metavar="N",
        help="engagements per noise setting (default 50)",
    )
    p.add_argument("--seed", type=int, default=2019, metavar="N", help="random seed (default 2019)")
    p.add_argument(
        "--skip-closed-loop",
        action="store_true",
        help="do not run the closed-loop launch (Figs. 5-6)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    if args.trials < 1 or args.seed < 0:
        raise CliError(f"--trials must be >= 1 and --seed >= 0, got {args.trials} and {args.seed}")
    from hil.paper.reproduce import reproduce  # numpy, scipy, matplotlib: only for this command

    print(f"reproduce: {args.trials} trials per setting, seed {args.seed}, folder {args.out}")
    result = reproduce(
        args.out, trials=args.trials, seed=args.seed, skip_closed_loop=args.skip_closed_loop
    )
    for row in result.table:
        print(f"  {row.item}: {row.verdict}")
    closed = result.closed_loop
    print(f"closed loop: {closed.status}: {closed.message}")
    for name in result.files:
        print(f"file: {result.out_dir / name}")
    return EXIT_PROBLEMS if closed.status == "failed" else EXIT_OK
