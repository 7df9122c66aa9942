"""What a user waits for, for `hil bench`: whole commands as subprocesses, as the user runs them.

- ``sim_command_s`` / ``sim_command_no_figures_s``: ``hil sim launch_flat`` from process start to
  exit, with its figures (every file written before exit) and with ``--no-figures``, each the
  median of `COMMAND_RUNS` runs;
- ``report_s`` / ``report_figures_s``: ``hil report --no-figures RUN`` (and with figures) of
  such a run folder, medians of `COMMAND_RUNS` runs;
- ``campaign_faults_s`` and ``campaign_cells_per_hour``: ``hil campaign faults --workers 2``,
  one run, its wall time (the cluster's start included) and its cells per hour;
- ``decode_peak_rss_mb``: the peak resident memory of ``hil decode`` of a candump log of about
  `DECODE_LOG_MB` MB (launch_flat's log repeated, each copy a new run of the same key: the
  decoder sees restarts, as in a long bench log).

Peak memory is the largest resident set of the measured process alone: a fresh wrapper
interpreter runs it as its only child and reads ``RUSAGE_CHILDREN`` (`peak_rss_mb`).
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hil.paper.bench_speed import cli_command

COMMAND_RUNS = 5
DECODE_LOG_MB = 500
USER_SCENARIO = "launch_flat"
COMMAND_TIMEOUT_S = 600
_RSS_WRAPPER = (
    "import resource, subprocess, sys\n"
    "code = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, code)\n"
)


def wall_s(
    command: Sequence[str], timeout_s: float = COMMAND_TIMEOUT_S, *, check: bool = True
) -> float:
    """The wall time of one run of `command` as a subprocess [s]; with `check`, raises if it
    fails."""
    t0 = time.perf_counter()
    subprocess.run(command, check=check, capture_output=True, timeout=timeout_s)
    return time.perf_counter() - t0


def peak_rss_mb(command: Sequence[str], timeout_s: float = COMMAND_TIMEOUT_S) -> float:
    """The peak resident set of `command` [MB], its output discarded; raises if it fails."""
    done = subprocess.run(
        [sys.executable, "-c", _RSS_WRAPPER, *command],
        check=True,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    kib, code = done.stdout.split()
    if int(code) not in (0, 1):  # 1: problems found (hil decode of a log with restarts)
        raise subprocess.CalledProcessError(int(code), list(command))
    return int(kib) / 1024


def _median_runs(command: Sequence[str], runs: int) -> tuple[float, list[float]]:
    times = [wall_s(command) for _ in range(runs)]
    return statistics.median(times), times


def bench_commands(workdir: Path, runs: int = COMMAND_RUNS) -> dict[str, Any]:
    """``hil sim`` and ``hil report`` as a user runs them (see the module doc)."""
    hil = cli_command()
    folder = workdir / "user_sim"
    sim = [*hil, "sim", USER_SCENARIO, "--out", str(folder)]
    with_figures, with_runs = _median_runs(sim, runs)
    no_figures, no_runs = _median_runs([*sim, "--no-figures"], runs)
    report, report_runs = _median_runs([*hil, "report", "--no-figures", str(folder)], runs)
    report_fig, report_fig_runs = _median_runs([*hil, "report", str(folder)], runs)
    return {
        "sim_command_s": with_figures,
        "sim_command_runs_s": with_runs,
        "sim_command_no_figures_s": no_figures,
        "sim_command_no_figures_runs_s": no_runs,
        "report_s": report,
        "report_runs_s": report_runs,
        "report_figures_s": report_fig,
        "report_figures_runs_s": report_fig_runs,
        "command_runs": runs,
    }


def bench_campaign(workdir: Path) -> dict[str, Any]:
    """``hil campaign faults --workers 2``: wall time and cells per hour (a failing cell is a
    result too: the exit status is not checked, campaign.json is read)."""
    out = workdir / "campaign_faults"
    command = [*cli_command(), "campaign", "faults", "--workers", "2", "--out", str(out)]
    t = wall_s(command, check=False)
    summary = json.loads((out / "campaign.json").read_text())
    cells = int(summary["cells_total"])
    return {
        "campaign_faults_s": t,
        "campaign_cells": cells,
        "campaign_cells_passed": int(summary["cells_passed"]),
        "campaign_cells_per_hour": cells / t * 3600,
    }


def long_log(source: Path, target: Path, megabytes: float = DECODE_LOG_MB) -> Path:
    """A candump log of about `megabytes` MB: `source` repeated, each copy shifted in time to
    follow the one before."""
    lines = source.read_text().splitlines()
    stamps = [float(line[1 : line.index(")")]) for line in lines]
    span = stamps[-1] - stamps[0] + 0.01
    bodies = [line[line.index(")") + 1 :] for line in lines]
    copies = max(1, round(megabytes * 1e6 / max(1, source.stat().st_size)))
    with target.open("w") as out:
        for c in range(copies):
            shift = c * span
            out.writelines(f"({t + shift:.6f}){b}\n" for t, b in zip(stamps, bodies, strict=True))
    return target


def bench_decode_memory(workdir: Path, megabytes: float = DECODE_LOG_MB) -> dict[str, Any]:
    """The peak resident memory of ``hil decode`` of a log of about `megabytes` MB."""
    folder = workdir / "user_sim"
    if not (folder / "bus.log").is_file():
        wall_s([*cli_command(), "sim", USER_SCENARIO, "--no-figures", "--out", str(folder)])
    log = long_log(folder / "bus.log", workdir / "long.log", megabytes)
    size_mb = log.stat().st_size / 1e6
    rss = peak_rss_mb([*cli_command(), "decode", "--dbc", str(folder / "clutch_hil.dbc"), str(log)])
    log.unlink()
    return {"decode_peak_rss_mb": rss, "decode_log_mb": size_mb}
