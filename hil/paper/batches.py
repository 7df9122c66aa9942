"""The identification batches of Figs. 1-3: the firmware's trust region (TR), Algorithm 1 as
written (A1) and Levenberg-Marquardt (LM) on seeded synthetic slip phases at the paper's noise
levels.

- `engagement_batch` / `identify_batch` / `summarise_batch`: `trials` slip phases per noise
  setting, each identified from both worst-case starts (the bounds l_lo and l_up of (17)) by
  `trust_region_kisspoint` (one run on the whole slip phase), by `algorithm1_kisspoint` and by
  `lm_kisspoint` on the same data: iterations (TR, A1: subproblems (19) whose step was tried;
  LM: Jacobian evaluations), RMSE of the final estimate against the truth, failures
  (|error| > tolerance_mm). A1 also runs with every choice of `RADIUS_CHOICES`.
- `run_sequence` / `summarise_sequences`: sequences of `engagements` launches (Algorithm 1's
  joint structure): the streaming `KissPointIdentifier` keeps its estimate from one engagement
  to the next (`reset_window` between engagements); A1 and LM are warm-started from their own
  previous estimate, one run per engagement; all start the first engagement at a bound.
- `lm_iterates_mm`: the LM iterates, for the figures.

Seeding (so anyone can regenerate one number by hand): the batch of setting i (0, 1, 2 for
Figs. 1, 2, 3) draws from ``numpy.random.default_rng([seed, 1, i])``, per trial in order
``kiss = rng.uniform(*kiss_range_mm)``, ``ramp_end = rng.uniform(*ramp_end_range_mm)``, then
``make_engagement_data(rng, kiss, samples, var_T, var_x, x_end_mm=ramp_end)``; sequence j of
setting i draws from ``default_rng([seed, 2, i, j])``: ``kiss0 = rng.uniform(*kiss_range_mm)``,
then per engagement e ``ramp_end = rng.uniform(*ramp_end_range_mm)`` and
``make_engagement_data(rng, kiss0 + e * drift, samples, ...)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import scipy.optimize

from firmware_sim.tcu.kisspoint import (
    IdentResult,
    IdentStatus,
    KissPointIdentifier,
    kisspoint_residuals_nm,
    select_samples,
    trust_region_kisspoint,
)
from hil.paper.algorithm1 import RADIUS_CHOICES, Algorithm1Params, algorithm1_kisspoint
from hil.paper.config import PAPER_FIGURES, PaperFigure, ReproduceConfig
from hil.paper.identdata import EngagementData, NoiseSetting, make_engagement_data
from hil.paper.kisspoint_lm import lm_kisspoint
from hil.paper.records import MethodStats, RunRecord, SequenceRecord, SequenceSummary, SettingBatch

__all__ = [
    "engagement_batch",
    "identify_a1",
    "identify_batch",
    "identify_lm",
    "identify_tr",
    "lm_iterates_mm",
    "method_stats",
    "run_sequence",
    "summarise_batch",
    "summarise_sequences",
]


def engagement_batch(
    setting_index: int, config: ReproduceConfig
) -> list[tuple[float, float, EngagementData]]:
    """The seeded batch of one setting: (true kiss-point, ramp end, data) per trial."""
    setting = PAPER_FIGURES[setting_index].setting
    rng = np.random.default_rng([config.seed, 1, setting_index])
    out = []
    for _ in range(config.trials):
        out.append(_engagement(rng, float(rng.uniform(*config.kiss_range_mm)), setting, config))
    return out


def _engagement(
    rng: np.random.Generator, kiss_mm: float, setting: NoiseSetting, config: ReproduceConfig
) -> tuple[float, float, EngagementData]:
    """One synthetic engagement at the paper's noise of `setting`: (kiss-point, ramp end, data)."""
    ramp_end = float(rng.uniform(*config.ramp_end_range_mm))
    data = make_engagement_data(
        rng,
        kiss_mm,
        config.samples,
        setting.torque_noise_var_nm2,
        setting.xcls_noise_var_mm2,
        clutch=config.clutch,
        x_end_mm=ramp_end,
    )
    return kiss_mm, ramp_end, data


def _start_is_flat(data: EngagementData, start_mm: float, config: ReproduceConfig) -> bool:
    window = select_samples(
        data.x_mm, data.slip_rad_s, data.torque_hat_nm, config.ident, config.clutch
    )
    if window.n == 0:
        return True
    _, jac = kisspoint_residuals_nm(
        start_mm, window, config.clutch, config.ident.x_cls(config.clutch)
    )
    return bool(np.all(jac == 0.0))


def _settle_iterations(history: Sequence[float], tolerance_mm: float) -> int:
    """First k such that every iterate from k on is within tolerance of the last one."""
    final = history[-1]
    k = len(history) - 1
    while k > 0 and abs(history[k - 1] - final) <= tolerance_mm:
        k -= 1
    return k


def identify_tr(data: EngagementData, start_mm: float, config: ReproduceConfig) -> IdentResult:
    """The trust-region method (17)-(20) on the whole slip phase `data` from `start_mm`."""
    return trust_region_kisspoint(
        data.x_mm, data.slip_rad_s, data.torque_hat_nm, start_mm, config.ident, config.clutch
    )


def identify_a1(
    data: EngagementData,
    start_mm: float,
    config: ReproduceConfig,
    params: Algorithm1Params | None = None,
) -> IdentResult:
    """Algorithm 1 as written on the same data, model and bounds as `identify_tr`."""
    return algorithm1_kisspoint(
        data.x_mm,
        data.slip_rad_s,
        data.torque_hat_nm,
        start_mm,
        config.ident,
        config.clutch,
        config.algorithm1 if params is None else params,
    )


def identify_lm(data: EngagementData, start_mm: float, config: ReproduceConfig) -> IdentResult:
    """The Levenberg-Marquardt baseline on the same data, model and bounds as `identify_tr`."""
    return lm_kisspoint(
        data.x_mm,
        data.slip_rad_s,
        data.torque_hat_nm,
        start_mm,
        config.clutch,
        params=config.ident,
    )


def identify_batch(
    batch: Sequence[tuple[float, float, EngagementData]], config: ReproduceConfig
) -> list[RunRecord]:
    """The three methods from both worst-case starts on every slip phase of a batch."""
    records = []
    for trial, (kiss, ramp_end, data) in enumerate(batch):
        for start in config.starts_mm:
            tr = identify_tr(data, start, config)
            a1 = identify_a1(data, start, config)
            lm = identify_lm(data, start, config)
            choices = tuple(
                identify_a1(data, start, config, p).estimate_mm for _, p in RADIUS_CHOICES
            )
            records.append(
                RunRecord(
                    trial=trial,
                    start_mm=start,
                    kiss_true_mm=kiss,
                    ramp_end_mm=ramp_end,
                    start_flat=_start_is_flat(data, start, config),
                    tr_estimate_mm=tr.estimate_mm,
                    tr_iterations=tr.iterations,
                    tr_status=tr.status.name,
                    tr_settle_iterations=_settle_iterations(tr.history_mm, config.tolerance_mm),
                    tr_history_mm=tr.history_mm,
                    a1_estimate_mm=a1.estimate_mm,
                    a1_iterations=a1.iterations,
                    a1_status=a1.status.name,
                    a1_history_mm=a1.history_mm,
                    a1_choice_estimates_mm=choices,
                    lm_estimate_mm=lm.estimate_mm,
                    lm_iterations=lm.iterations,
                    lm_function_evals=lm.n_function_evals,
                    lm_status=lm.status.name,
                )
            )
    return records


def method_stats(
    errors_mm: Sequence[float], iterations: Sequence[int] | None, tolerance_mm: float
) -> MethodStats:
    """RMSE, max |error|, failures (|error| > tolerance) and iteration min/median/max (of all
    runs, and of the runs that did not fail)."""
    e = np.abs(np.asarray(errors_mm, dtype=float))
    if e.size == 0:
        raise ValueError("method_stats needs at least one error")
    its = None if iterations is None else np.asarray(iterations, dtype=int)
    ok = e <= tolerance_mm
    success = None
    if its is not None and np.any(ok):
        good = its[ok]
        success = (int(np.min(good)), float(np.median(good)), int(np.max(good)))
    return MethodStats(
        n=int(e.size),
        rmse_mm=float(math.sqrt(float(np.mean(e**2)))),
        max_abs_error_mm=float(np.max(e)),
        failures=int(np.count_nonzero(~ok)),
        iterations_median=None if its is None else float(np.median(its)),
        iterations_max=None if its is None else int(np.max(its)),
        iterations_min=None if its is None else int(np.min(its)),
        success_iterations=success,
    )


def _start_key(start_mm: float) -> str:
    return f"{start_mm:g}"


def summarise_batch(
    figure: PaperFigure, runs: Sequence[RunRecord], config: ReproduceConfig
) -> SettingBatch:
    tol = config.tolerance_mm

    def stats(rs: Sequence[RunRecord], method: str) -> MethodStats:
        errors = [getattr(r, f"{method}_error_mm") for r in rs]
        return method_stats(errors, [getattr(r, f"{method}_iterations") for r in rs], tol)

    def failures(rs: Sequence[RunRecord], method: str) -> int:
        return sum(1 for r in rs if abs(getattr(r, f"{method}_error_mm")) > tol)

    by_start = {_start_key(s): [r for r in runs if r.start_mm == s] for s in config.starts_mm}
    flat = [r for r in runs if r.start_flat]
    differ = [r for r in runs if abs(r.tr_estimate_mm - r.a1_estimate_mm) > tol]
    return SettingBatch(
        figure=figure,
        runs=tuple(runs),
        tr=stats(runs, "tr"),
        lm=stats(runs, "lm"),
        tr_by_start={k: stats(v, "tr") for k, v in by_start.items()},
        lm_by_start={k: stats(v, "lm") for k, v in by_start.items()},
        tr_settle=method_stats(
            [r.tr_error_mm for r in runs], [r.tr_settle_iterations for r in runs], tol
        ),
        tr_all_converged=all(r.tr_status == IdentStatus.CONVERGED.name for r in runs),
        lm_failures_from_flat_start=failures(flat, "lm"),
        lm_failures_at_start=sum(
            1 for r in runs if r.lm_estimate_mm == r.start_mm and abs(r.lm_error_mm) > tol
        ),
        a1=stats(runs, "a1"),
        a1_by_start={k: stats(v, "a1") for k, v in by_start.items()},
        a1_all_converged=all(r.a1_status == IdentStatus.CONVERGED.name for r in runs),
        a1_failures_from_flat_start=failures(flat, "a1"),
        a1_choice_failures={
            label: sum(1 for r in runs if abs(r.a1_choice_estimates_mm[i] - r.kiss_true_mm) > tol)
            for i, (label, _) in enumerate(RADIUS_CHOICES)
        },
        tr_a1_differ=len(differ),
        tr_a1_differ_flat=sum(1 for r in differ if r.start_flat),
    )


def run_sequence(
    setting_index: int, sequence: int, config: ReproduceConfig
) -> tuple[list[SequenceRecord], EngagementData]:
    """One seeded sequence from both starts; also returns its first engagement's data."""
    setting = PAPER_FIGURES[setting_index].setting
    rng = np.random.default_rng([config.seed, 2, setting_index, sequence])
    kiss0 = float(rng.uniform(*config.kiss_range_mm))
    engagements = []
    for e in range(config.engagements):
        kiss = kiss0 + e * config.drift_mm_per_engagement
        engagements.append(_engagement(rng, kiss, setting, config))
    records = []
    for start in config.starts_mm:
        ident = KissPointIdentifier(config.ident, config.clutch, initial_mm=start)
        lm_estimate = a1_estimate = start
        tr_est, tr_it, tr_runs, tr_upd, lm_est, lm_it = [], [], [], [], [], []
        a1_est, a1_it = [], []
        for _, _, data in engagements:
            ident.reset_window()
            iterations = runs = updated = 0
            for x, w, t in zip(data.x_mm, data.slip_rad_s, data.torque_hat_nm, strict=True):
                res = ident.add_sample(x, w, t)
                if res is not None:
                    runs += 1
                    iterations += res.iterations
                    updated += int(res.status.updates_estimate)
            tr_est.append(ident.estimate_mm)
            tr_it.append(iterations)
            tr_runs.append(runs)
            tr_upd.append(updated)
            a1 = identify_a1(data, a1_estimate, config)
            a1_estimate = a1.estimate_mm
            a1_est.append(a1.estimate_mm)
            a1_it.append(a1.iterations)
            lm = identify_lm(data, lm_estimate, config)
            lm_estimate = lm.estimate_mm
            lm_est.append(lm.estimate_mm)
            lm_it.append(lm.iterations)
        records.append(
            SequenceRecord(
                sequence=sequence,
                start_mm=start,
                kiss_true_mm=tuple(k for k, _, _ in engagements),
                ramp_end_mm=tuple(r for _, r, _ in engagements),
                tr_estimates_mm=tuple(tr_est),
                tr_iterations=tuple(tr_it),
                tr_slot_runs=tuple(tr_runs),
                tr_slots_updated=tuple(tr_upd),
                a1_estimates_mm=tuple(a1_est),
                a1_iterations=tuple(a1_it),
                lm_estimates_mm=tuple(lm_est),
                lm_iterations=tuple(lm_it),
            )
        )
    return records, engagements[0][2]


def summarise_sequences(
    figure: PaperFigure, records: Sequence[SequenceRecord], config: ReproduceConfig
) -> SequenceSummary:
    tol = config.tolerance_mm

    def stats(method: str, first_only: bool) -> MethodStats:
        errors: list[float] = []
        its: list[int] = []
        for r in records:
            est = getattr(r, f"{method}_estimates_mm")
            pairs = list(zip(est, r.kiss_true_mm, strict=True))
            errors += [e - k for e, k in (pairs[:1] if first_only else pairs)]
            runs = getattr(r, f"{method}_iterations")
            its += list(runs[:1] if first_only else runs)
        return method_stats(errors, its, tol)

    return SequenceSummary(
        figure=figure,
        records=tuple(records),
        tr=stats("tr", False),
        lm=stats("lm", False),
        tr_after_first=stats("tr", True),
        lm_after_first=stats("lm", True),
        a1=stats("a1", False),
        a1_after_first=stats("a1", True),
    )


_LM_DOMAIN_MARGIN_MM = 1e-6  # as in kisspoint_lm: the model is defined for 0 <= c < x_cls


def lm_iterates_mm(
    data: EngagementData, start_mm: float, config: ReproduceConfig
) -> tuple[float, ...]:
    """The LM iterates for a figure: the points where MINPACK evaluates the Jacobian.

    MINPACK's lmder evaluates the Jacobian once per outer iteration, at each accepted iterate,
    so these points are c_0 (the start), c_1, ...; the final estimate ends the sequence. The
    same scipy call on the same residuals as `lm_kisspoint`, whose estimate must equal the
    last point (a ValueError otherwise: the trace would not show the baseline).
    """
    x_cls = config.ident.x_cls(config.clutch)
    window = select_samples(
        data.x_mm, data.slip_rad_s, data.torque_hat_nm, config.ident, config.clutch
    )
    if window.n == 0:
        raise ValueError("lm_iterates_mm: no usable samples")
    c_max = x_cls - _LM_DOMAIN_MARGIN_MM

    def clamp(c: float) -> float:
        return min(max(c, 0.0), c_max)

    points: list[float] = []

    def fun(theta: np.ndarray) -> np.ndarray:
        r, _ = kisspoint_residuals_nm(clamp(float(theta[0])), window, config.clutch, x_cls)
        return r

    def jac(theta: np.ndarray) -> np.ndarray:
        c = float(theta[0])
        if not points or points[-1] != clamp(c):
            points.append(clamp(c))
        if not 0.0 <= c <= c_max:
            return np.zeros((window.n, 1))
        _, j = kisspoint_residuals_nm(c, window, config.clutch, x_cls)
        return j[:, None]

    start = clamp(float(start_mm))
    sol = scipy.optimize.least_squares(fun, np.array([start]), jac=jac, method="lm")
    final = clamp(float(sol.x[0]))
    if not points or points[-1] != final:
        points.append(final)
    baseline = identify_lm(data, start_mm, config).estimate_mm
    if abs(baseline - final) > 1e-9:
        raise ValueError(
            f"lm_iterates_mm: trace ends at {final!r} mm but lm_kisspoint gives {baseline!r} mm"
        )
    return tuple(points)
