"""The comparison with the paper: verdicts and the rows of results.md.

Three kiss-point identifications are compared: the firmware's trust region (TR, what the TCU
runs: Algorithm 1 plus a zero-gradient probe and other additions), Algorithm 1 as written (A1,
`hil.paper.algorithm1`) and Levenberg-Marquardt (LM). The paper's "the proposed algorithm shows
better results than the Levenberg-Marquardt algorithm" is tested on both TR and A1, from each
worst-case start; the rows of Figs. 5-6 are `hil.paper.launch_rows`'.
"""

from __future__ import annotations

from collections.abc import Sequence

from hil.paper.config import ReproduceConfig
from hil.paper.identdata import NoiseSetting
from hil.paper.launch_rows import closed_loop_rows
from hil.paper.records import (
    ClosedLoopResult,
    MethodStats,
    SequenceSummary,
    SettingBatch,
    TableRow,
)

__all__ = ["build_table", "comparison_verdict", "iterations_verdict"]

METHOD_NAMES = {
    "tr": "firmware TR",
    "a1": "Algorithm 1 as written",
    "lm": "LM",
}


def iterations_verdict(paper_iterations: int, stats: MethodStats, all_converged: bool) -> str:
    """The paper: "convergence in N iterations" from the worst-case initial value.

    Compared on the runs that reached the kiss-point (|error| <= tolerance), by their range
    (fewest-most): "fewer than the paper (a-b vs N)" when the most is below N, "as many as the
    paper" when it is N, "more than the paper" above; "; k/n runs fail" is added when some runs
    did not reach the kiss-point, "never reaches the kiss-point" when none did, "; not converged
    in every run" when some stopped at their iteration limit.
    """
    if stats.success_iterations is None:
        return f"never reaches the kiss-point ({stats.failures}/{stats.n} runs fail)"
    low, _, high = stats.success_iterations
    if high < paper_iterations:
        word = "fewer than the paper"
    elif high == paper_iterations:
        word = "as many as the paper"
    else:
        word = "more than the paper"
    verdict = f"{word} ({low}-{high} vs {paper_iterations})"
    if stats.failures:
        verdict += f"; {stats.failures}/{stats.n} runs fail"
    if not all_converged:
        verdict += "; not converged in every run"
    return verdict


def comparison_verdict(
    tr: MethodStats, lm: MethodStats, tie_mm: float, name: str = "TR"
) -> tuple[str, str]:
    """The paper: the trust-region method "shows better results" than LM.

    TR (called `name` in the why) better: fewer failures, or as many and an RMSE lower by more
    than tie_mm. A tie (same failures, RMSEs within tie_mm: the two minimise the same objective)
    and LM better differ.
    """
    if tr.failures < lm.failures:
        return "agrees", f"{name} fails {tr.failures}/{tr.n}, LM {lm.failures}/{lm.n}"
    if tr.failures == lm.failures:
        if tr.rmse_mm < lm.rmse_mm - tie_mm:
            gain = lm.rmse_mm - tr.rmse_mm
            return "agrees", f"same failures, {name} RMSE lower by {gain:.4f} mm"
        if abs(tr.rmse_mm - lm.rmse_mm) <= tie_mm:
            return (
                "differs",
                f"a tie: same failures ({tr.failures}), RMSEs within {tie_mm:g} mm "
                "(same objective, same minimiser)",
            )
    return "differs", f"LM better: {name} fails {tr.failures}, LM {lm.failures}"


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


def _iteration_text(s: MethodStats, name: str) -> str:
    text = f"{name} median {s.iterations_median:g}, max {s.iterations_max}"
    if s.success_iterations is not None:
        low, median, high = s.success_iterations
        text += f" (runs that reach the kiss-point: {low}-{high}, median {median:g})"
    return text


def _iteration_rows(b: SettingBatch, config: ReproduceConfig) -> list[TableRow]:
    f = b.figure
    paper = f"{f.iterations} iterations from the worst-case initial value"
    runs = f"over {b.tr.n} runs ({config.trials} engagements x 2 bound starts)"
    tr_why = (
        "every run converged" if b.tr_all_converged else "some runs stopped at max_iterations"
    ) + (
        f"; within {config.tolerance_mm:g} mm of the final value after median "
        f"{b.tr_settle.iterations_median:g}, max {b.tr_settle.iterations_max}; "
        f"{_iteration_text(b.lm, 'LM')} Jacobian evaluations"
    )
    a1_stuck = sum(1 for r in b.runs if r.a1_iterations == 0 and r.a1_estimate_mm == r.start_mm)
    a1_why = (
        f"{a1_stuck} runs stop at their start with 0 iterations (a flat objective: g = H = 0, "
        f"s = 0 solves (19)); {b.a1_failures_from_flat_start} of its {b.a1.failures} failures "
        "start on a flat objective"
    )
    return [
        TableRow(
            f"Fig. {f.number}: iterations to converge, firmware TR ({_noise_text(f.setting)})",
            paper,
            f"{_iteration_text(b.tr, 'TR')} {runs}",
            iterations_verdict(f.iterations, b.tr, b.tr_all_converged),
            tr_why,
        ),
        TableRow(
            f"Fig. {f.number}: iterations to converge, Algorithm 1 as written "
            f"({_noise_text(f.setting)})",
            paper,
            f"{_iteration_text(b.a1, 'A1')} {runs}",
            iterations_verdict(f.iterations, b.a1, b.a1_all_converged),
            a1_why,
        ),
    ]


def _lm_failure_text(b: SettingBatch) -> str:
    if not b.lm.failures:
        return ""
    return (
        f"; of LM's {b.lm.failures} failures, {b.lm_failures_from_flat_start} start on a flat "
        "objective (no usable sample beyond the start: zero gradient) and "
        f"{b.lm_failures_at_start} end exactly at their start"
    )


def _tr_vs_lm_row(b: SettingBatch, config: ReproduceConfig) -> TableRow:
    tie = config.ident.step_tol_mm
    verdict, why = comparison_verdict(b.tr, b.lm, tie)
    per_start = []
    for key, tr_s in b.tr_by_start.items():
        v, w = comparison_verdict(tr_s, b.lm_by_start[key], tie)
        per_start.append(f"from {key} mm: {v} ({w})")
    f = b.figure
    return TableRow(
        f"Fig. {f.number}: TR vs LM, one engagement ({_noise_text(f.setting)})",
        "trust region better than LM",
        f"firmware TR {_fmt_stats(b.tr)}; LM {_fmt_stats(b.lm)}",
        verdict,
        why + "; " + "; ".join(per_start) + _lm_failure_text(b),
    )


def _a1_vs_lm_rows(b: SettingBatch, config: ReproduceConfig) -> list[TableRow]:
    """Algorithm 1 as written against LM, one row per worst-case start."""
    tol, f, rows = config.tolerance_mm, b.figure, []
    for key, a1 in b.a1_by_start.items():
        lm = b.lm_by_start[key]
        runs = [r for r in b.runs if f"{r.start_mm:g}" == key]
        a1_fail = [r for r in runs if abs(r.a1_error_mm) > tol]
        both = sum(1 for r in a1_fail if abs(r.lm_error_mm) > tol)
        flat = sum(1 for r in a1_fail if r.start_flat)
        verdict, why = comparison_verdict(a1, lm, config.ident.step_tol_mm, "A1")
        if a1_fail:
            why += (
                f"; {both} of A1's {len(a1_fail)} failures are LM failures too, {flat} start on "
                "a flat objective (A1 stops there: no probe)"
            )
        rows.append(
            TableRow(
                f"Fig. {f.number}: Algorithm 1 as written vs LM, one engagement, start {key} mm "
                f"({_noise_text(f.setting)})",
                "trust region better than LM",
                f"A1 {_fmt_stats(a1, True)}; LM {_fmt_stats(lm, True)}",
                verdict,
                why,
            )
        )
    return rows


def _additions_row(b: SettingBatch, config: ReproduceConfig) -> TableRow:
    """The firmware's TR against Algorithm 1 as written: the share of the additions."""
    tol, f = config.tolerance_mm, b.figure
    same = [abs(r.tr_estimate_mm - r.a1_estimate_mm) for r in b.runs]
    close = [d for d in same if d <= tol]
    choices = ", ".join(f"{label}: {n}" for label, n in b.a1_choice_failures.items())
    measured = (
        f"firmware TR {_fmt_stats(b.tr)}; A1 {_fmt_stats(b.a1)}; estimates differ by more than "
        f"{tol:g} mm in {b.tr_a1_differ}/{len(b.runs)} runs, {b.tr_a1_differ_flat} of them start "
        f"on a flat objective; elsewhere max |TR - A1| {max(close, default=0.0):.4f} mm; A1 "
        f"failures at the ends of the 8.3 intervals: {choices}"
    )
    if b.tr_a1_differ == 0:
        return TableRow(
            f"Fig. {f.number}: firmware TR vs Algorithm 1 as written ({_noise_text(f.setting)})",
            "Algorithm 1 is the proposed method",
            measured,
            "agrees",
            "the firmware's additions change no estimate by more than the tolerance",
        )
    share = (
        "all of them start on a flat objective: the difference is the firmware's zero-gradient "
        "probe"
        if b.tr_a1_differ_flat == b.tr_a1_differ
        else f"{b.tr_a1_differ - b.tr_a1_differ_flat} do not start flat: other additions count"
    )
    return TableRow(
        f"Fig. {f.number}: firmware TR vs Algorithm 1 as written ({_noise_text(f.setting)})",
        "Algorithm 1 is the proposed method",
        measured,
        "differs",
        f"the firmware fails {b.tr.failures}, Algorithm 1 as written {b.a1.failures}; of the "
        f"{b.tr_a1_differ} runs that differ, {share}",
    )


def _sequence_rows(s: SequenceSummary, config: ReproduceConfig) -> list[TableRow]:
    f, tie, tol = s.figure, config.ident.step_tol_mm, config.tolerance_mm
    head = f"Fig. {f.number}: %s across {config.engagements} engagements ({_noise_text(f.setting)})"
    scope = f"after every engagement of {config.sequences} sequences x 2 starts"
    rows = []
    for method, name, first in (("tr", "TR vs LM", s.tr_after_first), ("a1", "", s.a1_after_first)):
        stats = getattr(s, method)
        label = "TR" if method == "tr" else "A1"
        verdict, why = comparison_verdict(stats, s.lm, tie, label)
        per_start = []
        for start in config.starts_mm:
            recs = [r for r in s.records if r.start_mm == start]
            fails = {
                m: sum(
                    abs(e - k) > tol
                    for r in recs
                    for e, k in zip(getattr(r, f"{m}_estimates_mm"), r.kiss_true_mm, strict=True)
                )
                for m in (method, "lm")
            }
            per_start.append(f"from {start:g} mm: {label} fails {fails[method]}, LM {fails['lm']}")
        rows.append(
            TableRow(
                head % (name or "Algorithm 1 as written vs LM"),
                "trust region better than LM",
                f"{scope}: {label} {_fmt_stats(stats)}; LM {_fmt_stats(s.lm)}; after engagement 1 "
                f"only: {label} failures {first.failures}/{first.n}, LM "
                f"{s.lm_after_first.failures}/{s.lm_after_first.n}",
                verdict,
                why + "; " + "; ".join(per_start),
            )
        )
    return rows


def build_table(
    batches: Sequence[SettingBatch],
    sequences: Sequence[SequenceSummary],
    closed: ClosedLoopResult,
    config: ReproduceConfig,
) -> list[TableRow]:
    rows = []
    for b in batches:
        rows += _iteration_rows(b, config)
    for b in batches:
        rows.append(_tr_vs_lm_row(b, config))
        rows += _a1_vs_lm_rows(b, config)
        rows.append(_additions_row(b, config))
    for s in sequences:
        rows += _sequence_rows(s, config)
    rows += closed_loop_rows(closed, config)
    return rows
