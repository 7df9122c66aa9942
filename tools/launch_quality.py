#!/usr/bin/env python3
"""Launch quality over seeds from `hil sim` bus logs (`hil.paper.launch_quality`).

    .venv/bin/python tools/launch_quality.py [--seeds 10] [--scenario launch_flat ...]
        [--set section.key=value ...] [--json out.json]

Prints the table of engagement time, max jerk, min engine speed, lurch measure, estimate RMS /
max / lag and request step per scenario and seed, each against the goals; the same as the
launch_quality section of `make bench`, with scenario overrides for comparisons.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from hil.paper.launch_quality import SCENARIOS, launch_quality, quality_table


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10, help="seeds 1..N (default 10)")
    p.add_argument(
        "--scenario", action="append", help="scenario (repeatable; default flat, uphill)"
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override")
    p.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error(f"--seeds must be >= 1, got {args.seeds}")
    with tempfile.TemporaryDirectory(prefix="hil-quality-") as work:
        results = launch_quality(
            Path(work),
            scenarios=tuple(args.scenario or SCENARIOS),
            seeds=range(1, args.seeds + 1),
            overrides=args.set,
            say=lambda text: print(text, file=sys.stderr),
        )
    print(quality_table(results))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0 if all(r["meets_goals"] for r in results["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
