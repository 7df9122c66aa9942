"""The comparison with the paper: verdicts, the table of results.md, and results.json."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.paper.config import ReproduceConfig
from hil.paper.identdata import NoiseSetting
from hil.paper.records import (
    ClosedLoopResult,
    MethodStats,
    ReproduceResult,
    SequenceSummary,
    SettingBatch,
    TableRow,
)

__all__ = [
    "build_table",
    "comparison_verdict",
    "iterations_verdict",
    "render_markdown",
    "results_json",
]


def iterations_verdict(
    paper_iterations: int, tr: MethodStats, all_converged: bool
) -> tuple[str, str]:
    """The paper: "convergence in N iterations" from the worst-case start, read as an upper bound.

    agrees when every run of the batch converged within N iterations, else differs.
    """
    assert tr.iterations_max is not None and tr.iterations_median is not None
    if not all_converged:
        return "differs", "some trust-region runs stopped at max_iterations without converging"
    if tr.iterations_max <= paper_iterations:
        fewer = (
            f"; ours needs fewer (median {tr.iterations_median:g}, max {tr.iterations_max})"
            if tr.iterations_max < paper_iterations
            else ""
        )
        return "agrees", f"every run converged within {paper_iterations}{fewer}"
    return (
        "differs",
        f"up to {tr.iterations_max} iterations (median {tr.iterations_median:g}) > {paper_iterations}",
    )


def comparison_verdict(tr: MethodStats, lm: MethodStats, tie_mm: float) -> tuple[str, str]:
    """The paper: the trust-region method "shows better results" than LM.

    TR better: fewer failures, or as many and an RMSE lower by more than tie_mm. A tie (same
    failures, RMSEs within tie_mm: the two minimise the same objective) and LM better differ.
    """
    if tr.failures < lm.failures:
        return "agrees", f"TR fails {tr.failures}/{tr.n}, LM {lm.failures}/{lm.n}"
    if tr.failures == lm.failures:
        if tr.rmse_mm < lm.rmse_mm - tie_mm:
            return "agrees", f"same failures, TR RMSE lower by {lm.rmse_mm - tr.rmse_mm:.4f} mm"
        if abs(tr.rmse_mm - lm.rmse_mm) <= tie_mm:
            return (
                "differs",
                f"a tie: same failures ({tr.failures}), RMSEs within {tie_mm:g} mm "
                "(same objective, same minimiser)",
            )
    return "differs", f"LM better: TR fails {tr.failures}, LM {lm.failures}"


def _fmt_stats(s: MethodStats, iterations: bool = False) -> str:
    text = f"RMSE {s.rmse_mm:.4f} mm, failures {s.failures}/{s.n}"
    if iterations and s.iterations_median is not None:
        text += f", iterations median {s.iterations_median:g} max {s.iterations_max}"
    return text


def _noise_text(setting: NoiseSetting) -> str:
    parts = []
    if setting.torque_noise_var_nm2 > 0:
        parts.append(f"sigma_T^2 = {setting.torque_noise_var_nm2:g} N^2m^2")
    if setting.xcls_noise_var_mm2 > 0:
        parts.append(f"sigma_xcls^2 = {setting.xcls_noise_var_mm2:g} mm^2")
    return ", ".join(parts)


def build_table(
    batches: Sequence[SettingBatch],
    sequences: Sequence[SequenceSummary],
    closed: ClosedLoopResult,
    config: ReproduceConfig,
) -> list[TableRow]:
    rows = []
    for b in batches:
        f = b.figure
        verdict, why = iterations_verdict(f.iterations, b.tr, b.tr_all_converged)
        rows.append(
            TableRow(
                f"Fig. {f.number}: iterations to converge ({_noise_text(f.setting)})",
                f"{f.iterations} iterations from the worst-case initial value",
                f"TR median {b.tr.iterations_median:g}, max {b.tr.iterations_max} over {b.tr.n} "
                f"runs ({config.trials} engagements x 2 bound starts); within "
                f"{config.tolerance_mm:g} mm of the final value after median "
                f"{b.tr_settle.iterations_median:g}, max {b.tr_settle.iterations_max}; "
                f"LM median {b.lm.iterations_median:g}, max {b.lm.iterations_max} Jacobian "
                "evaluations",
                verdict,
                why,
            )
        )
    for b in batches:
        f = b.figure
        verdict, why = comparison_verdict(b.tr, b.lm, config.ident.step_tol_mm)
        per_start = []
        for key, tr_s in b.tr_by_start.items():
            v, w = comparison_verdict(tr_s, b.lm_by_start[key], config.ident.step_tol_mm)
            per_start.append(f"from {key} mm: {v} ({w})")
        why += "; " + "; ".join(per_start)
        if b.lm.failures:
            why += (
                f"; of LM's {b.lm.failures} failures, {b.lm_failures_from_flat_start} start on "
                "a flat objective (no usable sample beyond the start: zero gradient) and "
                f"{b.lm_failures_at_start} end exactly at their start"
            )
        rows.append(
            TableRow(
                f"Fig. {f.number}: TR vs LM, one engagement ({_noise_text(f.setting)})",
                "trust region better than LM",
                f"TR {_fmt_stats(b.tr)}; LM {_fmt_stats(b.lm)}",
                verdict,
                why,
            )
        )
    for s in sequences:
        f = s.figure
        verdict, why = comparison_verdict(s.tr, s.lm, config.ident.step_tol_mm)
        rows.append(
            TableRow(
                f"Fig. {f.number}: TR vs LM across {config.engagements} engagements "
                f"({_noise_text(f.setting)})",
                "trust region better than LM",
                f"after every engagement of {config.sequences} sequences x 2 starts: TR "
                f"{_fmt_stats(s.tr)}; LM {_fmt_stats(s.lm)}; after engagement 1 only: TR "
                f"failures {s.tr_after_first.failures}/{s.tr_after_first.n}, LM "
                f"{s.lm_after_first.failures}/{s.lm_after_first.n}",
                verdict,
                why,
            )
        )
    rows += _closed_loop_rows(closed, config)
    return rows


_CLOSED_LOOP_ITEMS = (
    (
        "Figs. 5-6: lock-up and engagement time",
        "comfortable lock-up, reasonable engagement time (no number given)",
    ),
    ("Figs. 5-6: engine stall", "no stall: w_e >= w_e^kill = 60 rad/s (13)"),
    ("Figs. 5-6: kiss-point in the loop", "identification robust enough to update x_cnt"),
    (
        "Figs. 5-6: plotted signals",
        "T_fc set-point, T_fc estimate, T_eng; w_engine, w_clutch, w_clutch^ref",
    ),
)


def _closed_loop_rows(closed: ClosedLoopResult, config: ReproduceConfig) -> list[TableRow]:
    """The four rows of Figs. 5-6, from the closed-loop run's metrics (or why there are none)."""
    items = _CLOSED_LOOP_ITEMS
    if closed.status != "ok" or closed.metrics is None:
        verdict = "not run" if closed.status == "skipped" else "differs"
        why = "" if closed.status == "skipped" else "the closed-loop run failed"
        return [
            TableRow(i, p, f"{closed.status}: {closed.message}", verdict, why) for i, p in items
        ]
    m = closed.metrics
    return [
        TableRow(*items[0], *_lockup_cells(m)),
        TableRow(*items[1], *_stall_cells(m)),
        TableRow(*items[2], *_kisspoint_cells(m, closed, config)),
        TableRow(*items[3], *_signal_cells(closed)),
    ]


def _lockup_cells(m: dict[str, Any]) -> tuple[str, str, str]:
    """measured, verdict, why of the lock-up row."""
    t_eng = m.get("engagement_time_s")
    locked = bool(m.get("lockup_reached"))
    measured = (
        f"lock-up reached: {locked}; engagement time "
        + ("n/a" if t_eng is None else f"{t_eng:.2f} s")
        + (
            ""
            if m.get("lockup_slip_accel_rad_s2") is None
            else f"; slip acceleration at lock-up {m['lockup_slip_accel_rad_s2']:.1f} rad/s^2"
        )
    )
    if locked:
        return (
            measured,
            "agrees",
            "lock-up reached; the paper gives no number for the time or the comfort",
        )
    return measured, "differs", "no lock-up"


def _stall_cells(m: dict[str, Any]) -> tuple[str, str, str]:
    """measured, verdict, why of the engine-stall row."""
    stalled = m.get("stalled")
    w_min = m.get("min_engine_speed_rad_s")
    ok = stalled is False and w_min is not None and w_min >= 60.0
    measured = f"stalled: {stalled}; min engine speed " + (
        "n/a" if w_min is None else f"{w_min:.1f} rad/s"
    )
    if ok:
        return measured, "agrees", "no stall, engine speed stayed >= 60 rad/s"
    return measured, "differs", "stall or engine speed below 60 rad/s"


def _kisspoint_cells(
    m: dict[str, Any], closed: ClosedLoopResult, config: ReproduceConfig
) -> tuple[str, str, str]:
    """measured, verdict, why of the kiss-point row."""
    err = m.get("kisspoint_error_mm")
    ok = err is not None and abs(err) <= config.tolerance_mm
    measured = (
        "estimate "
        + (
            "n/a"
            if m.get("kisspoint_estimate_mm") is None
            else f"{m['kisspoint_estimate_mm']:.3f} mm"
        )
        + ", true "
        + ("n/a" if m.get("kisspoint_true_mm") is None else f"{m['kisspoint_true_mm']:.3f} mm")
        + ", error "
        + ("n/a" if err is None else f"{err:+.3f} mm")
        + (
            ""
            if closed.kisspoint_initial_mm is None
            else f" (the TCU's first reported estimate: {closed.kisspoint_initial_mm:.3f} mm)"
        )
    )
    if ok:
        return measured, "agrees", f"|error| <= {config.tolerance_mm:g} mm"
    return measured, "differs", f"|error| > {config.tolerance_mm:g} mm or no estimate"


def _signal_cells(closed: ClosedLoopResult) -> tuple[str, str, str]:
    """measured, verdict, why of the plotted-signals row."""
    samples = closed.signal_samples or {}
    missing = [k for k, v in samples.items() if v == 0]
    measured = ", ".join(f"{k.split('.')[1]}: {v} samples" for k, v in samples.items())
    if not missing:
        return measured, "agrees", "every signal logged"
    return measured, "differs", "not logged: " + ", ".join(missing)


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_markdown(result: ReproduceResult) -> str:
    c = result.config
    lines = [
        "# Reproduction of the paper's section 5",
        "",
        f"Generated by `hil reproduce --trials {c.trials} --seed {c.seed}` "
        f"({c.sequences} sequences of {c.engagements} engagements, {c.samples} slip-phase samples "
        f"per engagement, true kiss-point drawn in [{c.kiss_range_mm[0]:g}, "
        f"{c.kiss_range_mm[1]:g}] mm, ramp end in [{c.ramp_end_range_mm[0]:g}, "
        f"{c.ramp_end_range_mm[1]:g}] mm, drift {c.drift_mm_per_engagement:g} mm per engagement, "
        f"worst-case starts {c.starts_mm[0]:g} and {c.starts_mm[1]:g} mm, failure: |error| > "
        f"{c.tolerance_mm:g} mm). Every number below is computed; `results.json` holds every run.",
        "",
        "| item | paper | measured | verdict | why |",
        "|---|---|---|---|---|",
    ]
    for r in result.table:
        lines.append(
            "| "
            + " | ".join(_md_cell(x) for x in (r.item, r.paper, r.measured, r.verdict, r.why))
            + " |"
        )
    lines += [
        "",
        "## One engagement, by start",
        "",
        "| figure | start [mm] | TR RMSE [mm] | TR failures | TR iterations median / max "
        "| LM RMSE [mm] | LM failures | LM iterations median / max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for b in result.batches:
        for key, tr in b.tr_by_start.items():
            lm = b.lm_by_start[key]
            lines.append(
                f"| Fig. {b.figure.number} | {key} | {tr.rmse_mm:.4f} | {tr.failures}/{tr.n} | "
                f"{tr.iterations_median:g} / {tr.iterations_max} | {lm.rmse_mm:.4f} | "
                f"{lm.failures}/{lm.n} | {lm.iterations_median:g} / {lm.iterations_max} |"
            )
    lines += [
        "",
        "## Definitions",
        "",
        "- TR iterations: subproblems (19) solved until the projected Gauss-Newton step is below "
        f"{c.ident.step_tol_mm:g} mm (`IdentResult.iterations`); LM iterations: Jacobian "
        "evaluations of MINPACK (one per outer iteration).",
        "- Iterations verdict: the paper's count read as an upper bound from the worst-case "
        "start; agrees when every run of the batch converged within it.",
        "- TR vs LM verdict: agrees when TR has fewer failures, or as many and an RMSE lower by "
        f"more than {c.ident.step_tol_mm:g} mm; a tie or LM better differs.",
        "- Across engagements: the trust region is the streaming identifier of Algorithm 1 "
        f"(window {c.ident.window_samples}, slot {c.ident.slot_samples} samples), its estimate "
        "carried from one engagement to the next; LM runs once per engagement, started from its "
        "previous estimate.",
        "",
        "## Files",
        "",
    ]
    lines += [f"- `{name}`" for name in result.files]
    if result.closed_loop.status != "ok":
        lines += ["", f"Closed loop {result.closed_loop.status}: {result.closed_loop.message}."]
    return "\n".join(lines) + "\n"


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _plain(value.item())
    return value


def results_json(result: ReproduceResult) -> dict[str, Any]:
    """Everything of the result as plain JSON (NaN/inf as null)."""
    return _plain(
        {
            "config": result.config,
            "batches": result.batches,
            "sequences": result.sequences,
            "closed_loop": result.closed_loop,
            "figures": result.figures,
            "table": result.table,
            "files": result.files,
        }
    )
