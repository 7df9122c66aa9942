"""Launch quality over seeds, as an audit measures it: `hil sim` runs, their bus logs decoded.

Per scenario and seed, from the run's `bus.log` through the DBC (`hil.analysis.report`): engagement time,
max jerk (launch to lock-up + 1 s), minimum engine speed, slip acceleration at lock-up (the
lurch measure), stall, the clutch-torque estimate against the truth while slipping (RMS, max,
lag) and the largest step of the sent torque request; each row checked against the goals of
`GOALS` (launch_flat engagement <= 1.5 s, launch_uphill <= 1.8 s, jerk <= 10 m/s^3, estimate
RMS <= 2.5 Nm and max <= 8 Nm at lag 0, requests within 20 Nm per step, no stall).

`launch_quality(workdir, scenarios, seeds)` returns the rows and a summary; `quality_table`
prints them. `hil bench` runs it over seeds 1-10 of launch_flat and launch_uphill (section
``launch_quality``); ``tools/launch_quality.py`` is the same from the command line, with
scenario overrides.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from hil.analysis.report import compute_metrics, load_trace
from hil.protocol import Protocol
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

SCENARIOS = ("launch_flat", "launch_uphill")
SEEDS = tuple(range(1, 11))
JERK_MAX_M_S3 = 10.0
ENGAGEMENT_MAX_S = {"launch_flat": 1.5, "launch_uphill": 1.8}
ESTIMATE_RMS_MAX_NM = 2.5
ESTIMATE_MAX_NM = 8.0
REQUEST_STEP_MAX_NM = 20.0
GOALS = (
    f"engagement <= {ENGAGEMENT_MAX_S} s, max jerk <= {JERK_MAX_M_S3} m/s^3, estimate in slip "
    f"RMS <= {ESTIMATE_RMS_MAX_NM} Nm and max <= {ESTIMATE_MAX_NM} Nm at lag 0, request steps "
    f"<= {REQUEST_STEP_MAX_NM} Nm, no stall"
)
COLUMNS = (
    ("engagement_time_s", "engagement [s]", "{:.2f}"),
    ("max_jerk_m_s3", "max jerk [m/s^3]", "{:.1f}"),
    ("min_engine_speed_rad_s", "min w_e [rad/s]", "{:.1f}"),
    ("lockup_slip_accel_rad_s2", "slip accel at lock-up [rad/s^2]", "{:+.0f}"),
    ("estimate_rms_nm", "estimate RMS [Nm]", "{:.2f}"),
    ("estimate_max_nm", "estimate max [Nm]", "{:.1f}"),
    ("estimate_lag_steps", "lag", "{:d}"),
    ("torque_request_step_max_nm", "request step [Nm]", "{:.1f}"),
)


def _row(scenario: str, seed: int, metrics: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"scenario": scenario, "seed": seed}
    for key, _, _ in COLUMNS:
        row[key] = metrics.get(key)
    row["stalled"] = metrics.get("stalled")
    row["meets_goals"] = _meets(scenario, row)
    return row


def _meets(scenario: str, row: dict[str, Any]) -> bool:
    def below(key: str, limit: float) -> bool:
        value = row.get(key)
        return value is not None and math.isfinite(value) and value <= limit

    return (
        below("engagement_time_s", ENGAGEMENT_MAX_S.get(scenario, math.inf))
        and below("max_jerk_m_s3", JERK_MAX_M_S3)
        and below("estimate_rms_nm", ESTIMATE_RMS_MAX_NM)
        and below("estimate_max_nm", ESTIMATE_MAX_NM)
        and row.get("estimate_lag_steps") == 0
        and below("torque_request_step_max_nm", REQUEST_STEP_MAX_NM + 1e-6)
        and row.get("stalled") is False
    )


def launch_quality(
    workdir: Path,
    scenarios: Sequence[str] = SCENARIOS,
    seeds: Iterable[int] = SEEDS,
    overrides: Sequence[str] = (),
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run every scenario at every seed with `hil sim` in workdir and measure the bus logs."""
    protocol = Protocol()
    rows = []
    seeds = tuple(seeds)
    for name in scenarios:
        scenario = load_scenario(name, list(overrides))
        for seed in seeds:
            folder = Path(workdir) / f"{name}-seed{seed}"
            folder.mkdir(parents=True, exist_ok=True)
            simulate(scenario, folder, seed=seed)
            rows.append(_row(name, seed, compute_metrics(load_trace(folder / "bus.log", protocol))))
            say(f"  {name} seed {seed}: " + _cells(rows[-1]))
    return {"goals": GOALS, "overrides": list(overrides), "rows": rows, "summary": _summary(rows)}


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in dict.fromkeys(r["scenario"] for r in rows):
        mine = [r for r in rows if r["scenario"] == name]
        entry: dict[str, Any] = {
            "runs": len(mine),
            "meet_goals": sum(r["meets_goals"] for r in mine),
        }
        for key, _, _ in COLUMNS:
            values = [r[key] for r in mine if r[key] is not None]
            if values:
                entry[f"{key}_min"] = min(values)
                entry[f"{key}_max"] = max(values)
        out[name] = entry
    return out


def _cells(row: dict[str, Any]) -> str:
    cells = []
    for key, label, fmt in COLUMNS:
        value = row.get(key)
        cells.append(f"{label.split(' [')[0]} " + ("n/a" if value is None else fmt.format(value)))
    return ", ".join(cells) + ("" if row["meets_goals"] else "  (misses a goal)")


def quality_table(results: dict[str, Any]) -> str:
    """A markdown table of the rows, then one line per scenario."""
    head = "| scenario | seed | " + " | ".join(label for _, label, _ in COLUMNS) + " | goals |"
    rows = [head, "|---|---:|" + "---:|" * len(COLUMNS) + "---|"]
    for r in results["rows"]:
        cells = ["n/a" if r[key] is None else fmt.format(r[key]) for key, _, fmt in COLUMNS]
        mark = "met" if r["meets_goals"] else "MISSED"
        rows.append(f"| {r['scenario']} | {r['seed']} | " + " | ".join(cells) + f" | {mark} |")
    rows.append("")
    for name, s in results["summary"].items():
        rows.append(
            f"{name}: goals met in {s['meet_goals']}/{s['runs']} runs; engagement "
            f"{s.get('engagement_time_s_min', math.nan):.2f}-"
            f"{s.get('engagement_time_s_max', math.nan):.2f} s, max jerk up to "
            f"{s.get('max_jerk_m_s3_max', math.nan):.1f} m/s^3, estimate RMS up to "
            f"{s.get('estimate_rms_nm_max', math.nan):.2f} Nm, max up to "
            f"{s.get('estimate_max_nm_max', math.nan):.1f} Nm"
        )
    rows.append(f"goals: {results['goals']}")
    return "\n".join(rows)
