"""What `hil sim` does with a scenario, and how a run's report is said on the console: one
place for the command line (`hil.cli.sim`, `hil.cli.run`, `hil.cli.report`) and for a
campaign's `hil sim` cell run in its worker's process (`hil.campaign.inprocess`), so that both
print the same lines."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

from firmware_sim.timebase import STEP_S
from hil.errors import RunFailure

if TYPE_CHECKING:
    from hil.analysis.draw import FigureProcess
    from hil.faults.spec import FaultSpec
    from hil.run.keys import RunAuth
    from hil.scenario.load import Scenario

__all__ = ["print_report", "sim_and_report"]


def print_report(
    run_dir: Path, *, figures: bool = True, figure_process: FigureProcess | None = None
) -> dict[str, Any]:
    """Write the run folder's report (with `figures`, its PNGs: drawn by `figure_process`, a
    `hil.analysis.draw.FigureProcess` started when the run began, else here), print its summary
    and files; return the metrics. (A process started only now would not be done sooner than
    this one: `hil report` draws here.)"""
    from hil.analysis.report import summary_lines, write_report

    metrics = write_report(run_dir, figures=figures, figure_process=figure_process)
    for line in summary_lines(metrics):
        print("  " + line)
    print(f"report: {run_dir / 'metrics.json'}")
    for name in metrics.get("figures", []):
        print(f"figure: {run_dir / name}")
    return metrics


def sim_and_report(
    scenario: Scenario,
    folder: Path,
    *,
    seed: int | None,
    auth: RunAuth,
    faults: Sequence[FaultSpec],
    figures: bool,
    run_id: int | None = None,
) -> dict[str, Any]:
    """`hil sim`: the run (`hil.run.sim.simulate`) with its progress line on stderr, its speed
    and its report (`print_report`) on stdout; returns the metrics. A `RunFailure` ends the
    progress line and is raised (the caller says it)."""
    from hil.analysis.draw import FigureProcess
    from hil.run.progress import ProgressLine
    from hil.run.sim import simulate

    print(f"sim: {scenario.name}, in-process bus, folder {folder}", file=sys.stderr)
    line = ProgressLine(sys.stderr)
    # with figures, matplotlib is imported in the figure process while the run goes on here
    with FigureProcess() if figures else nullcontext() as process:
        try:
            result = simulate(
                scenario,
                folder,
                seed=seed,
                run_id=run_id,
                auth=auth,
                faults=faults,
                progress=lambda k, n: line.update(f"  t = {k * STEP_S:6.2f} / {n * STEP_S:.2f} s"),
            )
        except RunFailure:
            line.done("")
            raise
        line.done(f"  t = {result.steps * STEP_S:6.2f} s simulated: done")
        print(
            f"  {result.steps} steps in {result.wall_s:.1f} s wall: "
            f"{result.realtime_factor:.1f}x real time"
        )
        return print_report(folder, figures=figures, figure_process=process)
