"""`hil bench`: the TCU's parts side by side on closed-loop data, and the rig's speed
(`hil.paper.bench`)."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from hil.cli.common import EXIT_OK, CliError, number_in, seed

NAME = "bench"
HELP = "benchmark the TCU step, MPC solvers and identification on closed-loop data"
EXAMPLES = """\
  hil bench                                            # bench.json and bench.md in bench/
  hil bench --no-cvxpy --no-runs --out bench/quick
"""
"""`hil bench --help`'s examples (`hil.cli.build_parser`)."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description="Time the TCU step, the MPC on OSQP against an exact dense solver (daqp) and cvxpy, "
        "and the trust-region identification against Levenberg-Marquardt, side by side on the data of "
        "one closed-loop run; also hil sim and the lockstep three-process run as multiples of real "
        "time (medians of several runs), the cost of one frame through the protocol (encode, E2E, "
        "check, decode), the start-up time of `hil --help` and the launch quality of launch_flat and "
        "launch_uphill over seeds (hil sim, measured from the bus logs against the goals) and the "
        "peak memory of an hour of hil sim and of a flooded run. Prints a table and writes a JSON "
        "file.",
    )
    p.add_argument("--out", default="bench.json", help="JSON output (default bench.json)")
    p.add_argument(
        "--scenario",
        default="repeated_launches",
        help="closed-loop data (default repeated_launches)",
    )
    p.add_argument("--seed", type=seed, default=1)
    p.add_argument("--no-cvxpy", action="store_true", help="skip the cvxpy formulation")
    p.add_argument("--no-runs", action="store_true", help="skip the sim and lockstep speed runs")
    p.add_argument(
        "--no-user",
        action="store_true",
        help="skip the commands a user waits for (hil sim and hil report as processes, the "
        "faults campaign, hil decode's memory on a 500 MB log)",
    )
    p.add_argument(
        "--no-memory",
        action="store_true",
        help="skip the memory runs (peak RSS of an hour of repeated_launches in hil sim and of "
        "7 s under a 100 kHz flood: minutes)",
    )
    p.add_argument(
        "--quality-seeds",
        type=number_in(0, 100, integer=True),
        default=10,
        help="launch quality of launch_flat and launch_uphill over seeds 1..N (0: skip; "
        "default 10)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from hil.paper.bench import (
        DEV_EXTRA,
        BenchConfig,
        missing_modules,
        run_bench,
        table,
        write_bench,
    )
    from hil.scenario.load import ScenarioError, load_scenario

    missing = missing_modules(cvxpy=not args.no_cvxpy)
    if missing:
        raise CliError(
            f"the benchmark needs {' and '.join(missing)} (not installed here): "
            f"pip install 'clutch-hil[{DEV_EXTRA}]' (in a source checkout: pip install -e "
            f"'.[{DEV_EXTRA}]')"
            + ("; or skip cvxpy with --no-cvxpy" if missing == ["cvxpy"] else "")
        )
    try:
        load_scenario(args.scenario)
    except ScenarioError as exc:
        raise CliError(f"--scenario: {exc}") from None
    config = BenchConfig(
        scenario=args.scenario,
        seed=args.seed,
        cvxpy=not args.no_cvxpy,
        runs=not args.no_runs,
        user=not args.no_user,
        memory=not args.no_memory,
        quality_seeds=tuple(range(1, args.quality_seeds + 1)),
    )
    with tempfile.TemporaryDirectory(prefix="hil-bench-") as work:
        results = run_bench(config, Path(work), say=lambda text: print(text, file=sys.stderr))
    write_bench(results, args.out)
    print(table(results))
    print(f"bench: {args.out}")
    return EXIT_OK
