"""campaign.png: pass/fail heat map of the groups (their faults) against the scenarios (each
count in a colour that reads on its cell), and the distributions of engagement time, max jerk
and min engine speed over the cells held to the launch goals (a check of engagement time or
jerk: a cell whose checks replace them, a safe state or a stop, has no launch to count). Needs
the `plot` extra (matplotlib), as the run figures (`hil.analysis.figures`); without it, none."""

from __future__ import annotations

from pathlib import Path
from typing import Any

DISTRIBUTIONS = (
    ("engagement_time_s", "engagement time [s]"),
    ("max_jerk_m_s3", "max jerk [m/s^3]"),
    ("min_engine_speed_rad_s", "min engine speed [rad/s]"),
)
LAUNCH_GOALS = ("engagement_time_s", "max_jerk_m_s3")
"""A cell is held to the launch goals when one of its checks bounds one of these."""


def launch_cells(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The cells whose checks include a launch goal (`LAUNCH_GOALS`)."""
    return [
        c for c in cells if any(k["name"].startswith(LAUNCH_GOALS) for k in c.get("checks") or [])
    ]


def write_figure(cells: list[dict[str, Any]], path: Path, title: str) -> Path | None:
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(dict.fromkeys(_row(c) for c in cells))
    scenarios = list(dict.fromkeys(c["scenario"] for c in cells))
    rows = max(len(groups), 3)
    fig = plt.figure(figsize=(13, max(4.5, 0.3 * rows + 1.5)))
    grid = fig.add_gridspec(len(DISTRIBUTIONS), 2, width_ratios=(1.1, 1.0))
    _heat_map(fig.add_subplot(grid[:, 0]), cells, groups, scenarios)
    held = launch_cells(cells)
    for i, (key, label) in enumerate(DISTRIBUTIONS):
        ax = fig.add_subplot(grid[i, 1])
        _distribution(ax, held, key, label)
        if i == 0:
            ax.set_title(f"the {len(held)} cells held to the launch goals", fontsize=9)
    fig.suptitle(f"campaign {title}: {sum(c['passed'] for c in cells)}/{len(cells)} cells passed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _row(cell: dict[str, Any]) -> str:
    """A row of the heat map: a group, or one point of its sweep."""
    sweep = cell.get("sweep") or ""
    return sweep if sweep.startswith(cell["group"]) else f"{cell['group']} {sweep}".strip()


def _label(row: str, cells: list[dict[str, Any]]) -> str:
    fault = next(c["fault"] for c in cells if _row(c) == row)
    text = row if fault == "none" else f"{row}: {fault}"
    return text if len(text) <= 56 else text[:53] + "..."


def _heat_map(
    ax: Any, cells: list[dict[str, Any]], groups: list[str], scenarios: list[str]
) -> None:
    import numpy as np

    share = np.full((len(groups), len(scenarios)), np.nan)
    for i, g in enumerate(groups):
        for j, s in enumerate(scenarios):
            mine = [c for c in cells if _row(c) == g and c["scenario"] == s]
            if not mine:
                continue
            passed = sum(c["passed"] for c in mine)
            share[i, j] = passed / len(mine)
            # RdYlGn is dark at both ends: white there, black on its light middle
            ink = "white" if share[i, j] < 0.2 or share[i, j] > 0.8 else "black"
            ax.text(j, i, f"{passed}/{len(mine)}", ha="center", va="center", fontsize=8,
                    color=ink, fontweight="bold")  # fmt: skip
    ax.imshow(share, cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
    ax.set_xticks(range(len(scenarios)), scenarios, fontsize=8)
    ax.set_yticks(range(len(groups)), [_label(g, cells) for g in groups], fontsize=7)
    ax.set_title("cells passed of each row and scenario (green: all, red: none)", fontsize=9)


def _distribution(ax: Any, cells: list[dict[str, Any]], key: str, label: str) -> None:
    def values(passed: bool) -> list[float]:
        out = []
        for c in cells:
            v = (c["metrics"] or {}).get(key)
            if c["passed"] is passed and isinstance(v, int | float) and not isinstance(v, bool):
                out.append(float(v))
        return out

    import numpy as np

    good, bad = values(True), values(False)
    every = good + bad
    if every:
        lo, hi = min(every), max(every)
        wide = lo > 0 and hi > 20 * lo  # a few far cells (a jerk of hundreds): log bins
        bins = np.geomspace(lo, hi, 21) if wide and hi > lo else 20
        ax.hist([good, bad], bins=bins, stacked=True, color=["tab:green", "tab:red"])
        if wide:
            ax.set_xscale("log")
    ax.set_xlabel(label, fontsize=8)
    ax.set_ylabel("cells", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(["passed", "failed"], fontsize=7)
