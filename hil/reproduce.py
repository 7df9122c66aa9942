"""`hil reproduce`: regenerate the paper's results (section 5, Figs. 1-3, 5, 6) into a folder.

What is computed (everything seeded; one seed fixes every number):

- A batch per noise setting of `identdata.PAPER_NOISE_SETTINGS` (Fig. 1: torque-estimate noise
  variance 4.0943 N^2 m^2; Fig. 2: x_cls noise 0.002 mm^2; Fig. 3: 2.031 N^2 m^2 and
  0.001 mm^2): `trials` synthetic slip phases, each identified from both worst-case starts (the
  bounds l_lo and l_up of (17)) by the trust-region method (`trust_region_kisspoint`, one run on
  the whole slip phase) and by the Levenberg-Marquardt baseline (`lm_kisspoint`) on the same
  data. Measured: iterations (TR: subproblems (19) solved; LM: Jacobian evaluations), the
  error of the final estimate against the truth (RMSE) and failures (|error| > tolerance_mm).
- Sequences of `engagements` launches per setting (Algorithm 1's joint structure): the
  streaming `KissPointIdentifier` (sliding window, one TR run per slot) keeps its estimate from
  one engagement to the next (`reset_window` between engagements), and LM is warm-started from
  its own previous estimate; both start the first engagement at a bound. The true kiss-point is
  constant within a sequence by default (the paper: "average value of them are considered");
  `drift_mm_per_engagement` adds a wear-like drift.
- The closed-loop launch (Figs. 5, 6): `hil.run.simulate` on the `launch_flat` scenario, then
  `hil.report.write_report` (metrics.json, torques.png, speeds.png from the bus log).
  Skipped, with the reason in the table, when the TCU firmware (`firmware_sim/tcu/app.py`) is
  not there or when asked to.

Seeding (so anyone can regenerate one number by hand): the batch of setting i (0, 1, 2 for
Figs. 1, 2, 3) draws from ``numpy.random.default_rng([seed, 1, i])``, per trial in order
``kiss = rng.uniform(*kiss_range_mm)``, ``ramp_end = rng.uniform(*ramp_end_range_mm)``, then
``make_engagement_data(rng, kiss, samples, var_T, var_x, x_end_mm=ramp_end)``; sequence j of
setting i draws from ``default_rng([seed, 2, i, j])``: ``kiss0 = rng.uniform(*kiss_range_mm)``,
then per engagement e ``ramp_end = rng.uniform(*ramp_end_range_mm)`` and
``make_engagement_data(rng, kiss0 + e * drift, samples, ...)``.

Files written to the output folder: ``fig1_iterations.png``, ``fig2_engagements.png``,
``fig3_engagements.png``, ``fig5_torques.png`` and ``fig6_speeds.png`` (copies of the closed-loop
report's figures), ``closed_loop/`` (the run folder: bus.log, metrics.json, ...),
``results.md`` (the comparison table) and ``results.json`` (every number, per run).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.kisspoint import (
    IdentParams,
    IdentResult,
    IdentStatus,
    KissPointIdentifier,
    kisspoint_residuals_nm,
    select_samples,
    trust_region_kisspoint,
)
from hil.identdata import (
    PAPER_NOISE_SETTINGS,
    EngagementData,
    NoiseSetting,
    make_engagement_data,
)
from hil.kisspoint_lm import lm_kisspoint

__all__ = [
    "PAPER_FIGURES",
    "PaperFigure",
    "ReproduceConfig",
    "RunRecord",
    "MethodStats",
    "SettingBatch",
    "SequenceRecord",
    "SequenceSummary",
    "ClosedLoopResult",
    "FigureInfo",
    "TableRow",
    "ReproduceResult",
    "reproduce",
    "engagement_batch",
    "identify_batch",
    "run_sequence",
    "lm_iterates_mm",
    "method_stats",
    "iterations_verdict",
    "comparison_verdict",
    "summarise_batch",
    "summarise_sequences",
    "run_closed_loop",
    "plot_fig1",
    "plot_sequence_figure",
    "figure_info",
    "AxisInfo",
    "build_table",
    "render_markdown",
    "results_json",
]

TCU_APP_MODULE = "firmware_sim.tcu.app"


@dataclass(frozen=True)
class PaperFigure:
    """One of the paper's identification figures and what section 5 says about it.

    number: figure number; setting: its noise setting; iterations: "convergence in N
    iterations" from the worst-case initial value; caption: the paper's caption.
    """

    number: int
    setting: NoiseSetting
    iterations: int
    caption: str


PAPER_FIGURES: tuple[PaperFigure, ...] = (
    PaperFigure(1, PAPER_NOISE_SETTINGS[0], 6, "Estimation of the kiss-point during iterations"),
    PaperFigure(
        2, PAPER_NOISE_SETTINGS[1], 6, "Estimation of the kiss-point during different engagements"
    ),
    PaperFigure(
        3,
        PAPER_NOISE_SETTINGS[2],
        8,
        "Estimation of the kiss-point during different engagements in real scale",
    ),
)


def _check_range(name: str, value: tuple[float, float]) -> None:
    if not (
        len(value) == 2
        and all(isinstance(v, int | float) and math.isfinite(v) for v in value)
        and value[0] <= value[1]
    ):
        raise ValueError(
            f"{name} must be a finite (low, high) pair with low <= high, got {value!r}"
        )


@dataclass(frozen=True)
class ReproduceConfig:
    """What `reproduce` computes.

    trials: seeded slip phases per noise setting in the batch (each identified from both bounds).
    seed: the one seed (see the module docs for how it is split).
    sequences: seeded engagement sequences per noise setting.
    engagements: launches per sequence.
    samples: slip-phase samples per engagement (10 ms apart) [-].
    kiss_range_mm: range of the true kiss-point drawn per trial / per sequence [mm].
    ramp_end_range_mm: range of the end of the throwout ramp drawn per engagement [mm]; below
        l_up, a start at l_up sees no sample beyond it (a flat objective).
    drift_mm_per_engagement: change of the true kiss-point from one engagement to the next [mm].
    tolerance_mm: an estimate further than this from the truth is a failure [mm].
    figure_engagements: batch engagements overlaid in Fig. 1.
    scenario: closed-loop scenario for Figs. 5, 6; skip_closed_loop: do not run it.
    ident: identification parameters (bounds, window, slot, tolerances) of both methods.
    clutch: clutch map of the identification model (and of the data generator).
    """

    trials: int = 50
    seed: int = 2019
    sequences: int = 10
    engagements: int = 12
    samples: int = 150
    kiss_range_mm: tuple[float, float] = (3.7, 4.7)
    ramp_end_range_mm: tuple[float, float] = (5.8, 6.5)
    drift_mm_per_engagement: float = 0.0
    tolerance_mm: float = 0.05
    figure_engagements: int = 5
    scenario: str = "launch_flat"
    skip_closed_loop: bool = False
    ident: IdentParams = dataclasses.field(default_factory=IdentParams)
    clutch: ClutchMapParams = dataclasses.field(default_factory=ClutchMapParams)

    def __post_init__(self) -> None:
        for name, minimum in (
            ("trials", 1),
            ("sequences", 1),
            ("engagements", 1),
            ("samples", 2),
            ("figure_engagements", 1),
        ):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
                raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        _check_range("kiss_range_mm", self.kiss_range_mm)
        _check_range("ramp_end_range_mm", self.ramp_end_range_mm)
        if not (math.isfinite(self.tolerance_mm) and self.tolerance_mm > 0.0):
            raise ValueError(f"tolerance_mm must be positive, got {self.tolerance_mm!r}")
        if not math.isfinite(self.drift_mm_per_engagement):
            raise ValueError(
                f"drift_mm_per_engagement must be finite, got {self.drift_mm_per_engagement!r}"
            )
        lo, up = self.ident.lower_mm, self.ident.upper_mm
        kiss_last = self.kiss_range_mm[1] + max(0.0, self.drift_mm_per_engagement) * (
            self.engagements - 1
        )
        kiss_first = self.kiss_range_mm[0] + min(0.0, self.drift_mm_per_engagement) * (
            self.engagements - 1
        )
        if not (lo <= kiss_first and kiss_last <= up):
            raise ValueError(
                f"the true kiss-point ({kiss_first:.3f}..{kiss_last:.3f} mm with the drift) must "
                f"stay inside the identification bounds [{lo}, {up}] mm"
            )

    @property
    def starts_mm(self) -> tuple[float, float]:
        """The worst-case initial values: the bounds l_lo, l_up of (17) [mm]."""
        return (self.ident.lower_mm, self.ident.upper_mm)


# ------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class RunRecord:
    """One slip phase identified from one start by both methods.

    trial: index in the batch; start_mm: the worst-case start [mm]; kiss_true_mm: the truth
    [mm]; ramp_end_mm: end of the throwout ramp [mm]; start_flat: the objective is flat at the
    start (no usable sample beyond it: zero gradient); tr_*/lm_*: estimate [mm], iterations
    (TR: subproblems (19); LM: Jacobian evaluations), status; tr_settle_iterations: first
    iteration after which every TR iterate is within tolerance_mm of the final estimate;
    tr_history_mm: the TR iterates [mm].
    """

    trial: int
    start_mm: float
    kiss_true_mm: float
    ramp_end_mm: float
    start_flat: bool
    tr_estimate_mm: float
    tr_iterations: int
    tr_status: str
    tr_settle_iterations: int
    tr_history_mm: tuple[float, ...]
    lm_estimate_mm: float
    lm_iterations: int
    lm_function_evals: int
    lm_status: str

    @property
    def tr_error_mm(self) -> float:
        return self.tr_estimate_mm - self.kiss_true_mm

    @property
    def lm_error_mm(self) -> float:
        return self.lm_estimate_mm - self.kiss_true_mm


@dataclass(frozen=True)
class MethodStats:
    """Accuracy and effort of one method over a set of runs.

    n: runs; rmse_mm: root mean square error of the final estimates [mm]; max_abs_error_mm
    [mm]; failures: runs with |error| > tolerance [-]; iterations_median / iterations_max:
    iterations per run [-] (None where not counted).
    """

    n: int
    rmse_mm: float
    max_abs_error_mm: float
    failures: int
    iterations_median: float | None
    iterations_max: int | None


@dataclass(frozen=True)
class SettingBatch:
    """The batch of one paper figure: per-start and pooled statistics and every run."""

    figure: PaperFigure
    runs: tuple[RunRecord, ...]
    tr: MethodStats
    lm: MethodStats
    tr_by_start: dict[str, MethodStats]
    lm_by_start: dict[str, MethodStats]
    tr_settle: MethodStats
    tr_all_converged: bool
    lm_failures_from_flat_start: int
    lm_failures_at_start: int


@dataclass(frozen=True)
class SequenceRecord:
    """One sequence of engagements from one start (index 0 of each tuple = engagement 1).

    kiss_true_mm: truth per engagement [mm]; tr_estimates_mm: the streaming identifier's
    estimate at the end of each engagement [mm]; tr_iterations: its TR iterations summed over
    the engagement's slots; tr_slot_runs / tr_slots_updated: slots run and slots whose result
    updated the estimate; lm_estimates_mm / lm_iterations: LM warm-started from its previous
    estimate, one run per engagement.
    """

    sequence: int
    start_mm: float
    kiss_true_mm: tuple[float, ...]
    ramp_end_mm: tuple[float, ...]
    tr_estimates_mm: tuple[float, ...]
    tr_iterations: tuple[int, ...]
    tr_slot_runs: tuple[int, ...]
    tr_slots_updated: tuple[int, ...]
    lm_estimates_mm: tuple[float, ...]
    lm_iterations: tuple[int, ...]


@dataclass(frozen=True)
class SequenceSummary:
    """Errors after every engagement of every sequence (both starts pooled)."""

    figure: PaperFigure
    records: tuple[SequenceRecord, ...]
    tr: MethodStats
    lm: MethodStats
    tr_after_first: MethodStats
    lm_after_first: MethodStats


@dataclass(frozen=True)
class ClosedLoopResult:
    """The closed-loop launch: status "ok", "skipped" or "failed", and what it produced."""

    status: str
    message: str
    scenario: str
    run_dir: str | None = None
    metrics: dict[str, Any] | None = None
    figures: tuple[str, ...] = ()
    signal_samples: dict[str, int] | None = None
    steps: int | None = None
    wall_s: float | None = None
    kisspoint_initial_mm: float | None = None


@dataclass(frozen=True)
class AxisInfo:
    title: str
    xlabel: str
    ylabel: str
    legend: tuple[str, ...]


@dataclass(frozen=True)
class FigureInfo:
    """A written figure: file name, title, axes and figure-level legend (read from the Figure)."""

    name: str
    title: str
    axes: tuple[AxisInfo, ...]
    legend: tuple[str, ...] = ()


@dataclass(frozen=True)
class TableRow:
    """One row of results.md: what, the paper's statement, ours, verdict and why."""

    item: str
    paper: str
    measured: str
    verdict: str
    why: str


@dataclass(frozen=True)
class ReproduceResult:
    out_dir: Path
    config: ReproduceConfig
    batches: tuple[SettingBatch, ...]
    sequences: tuple[SequenceSummary, ...]
    closed_loop: ClosedLoopResult
    figures: tuple[FigureInfo, ...]
    table: tuple[TableRow, ...]
    files: tuple[str, ...]


# ------------------------------------------------------------------------ data and runs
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
    rng: np.random.Generator, kiss_mm: float, setting: Any, config: ReproduceConfig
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


def _tr(data: EngagementData, start_mm: float, config: ReproduceConfig) -> IdentResult:
    return trust_region_kisspoint(
        data.x_mm, data.slip_rad_s, data.torque_hat_nm, start_mm, config.ident, config.clutch
    )


def _lm(data: EngagementData, start_mm: float, config: ReproduceConfig) -> IdentResult:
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
    """Both methods from both worst-case starts on every slip phase of a batch."""
    records = []
    for trial, (kiss, ramp_end, data) in enumerate(batch):
        for start in config.starts_mm:
            tr = _tr(data, start, config)
            lm = _lm(data, start, config)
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
    """RMSE, max |error|, failures (|error| > tolerance) and iteration median/max."""
    e = np.abs(np.asarray(errors_mm, dtype=float))
    if e.size == 0:
        raise ValueError("method_stats needs at least one error")
    its = None if iterations is None else np.asarray(iterations, dtype=int)
    return MethodStats(
        n=int(e.size),
        rmse_mm=float(math.sqrt(float(np.mean(e**2)))),
        max_abs_error_mm=float(np.max(e)),
        failures=int(np.count_nonzero(e > tolerance_mm)),
        iterations_median=None if its is None else float(np.median(its)),
        iterations_max=None if its is None else int(np.max(its)),
    )


def _start_key(start_mm: float) -> str:
    return f"{start_mm:g}"


def summarise_batch(
    figure: PaperFigure, runs: Sequence[RunRecord], config: ReproduceConfig
) -> SettingBatch:
    tol = config.tolerance_mm

    def stats(rs: Sequence[RunRecord], method: str) -> MethodStats:
        if method == "tr":
            return method_stats([r.tr_error_mm for r in rs], [r.tr_iterations for r in rs], tol)
        return method_stats([r.lm_error_mm for r in rs], [r.lm_iterations for r in rs], tol)

    by_start = {_start_key(s): [r for r in runs if r.start_mm == s] for s in config.starts_mm}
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
        lm_failures_from_flat_start=sum(
            1 for r in runs if r.start_flat and abs(r.lm_error_mm) > tol
        ),
        lm_failures_at_start=sum(
            1 for r in runs if r.lm_estimate_mm == r.start_mm and abs(r.lm_error_mm) > tol
        ),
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
        lm_estimate = start
        tr_est, tr_it, tr_runs, tr_upd, lm_est, lm_it = [], [], [], [], [], []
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
            lm = _lm(data, lm_estimate, config)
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
                lm_estimates_mm=tuple(lm_est),
                lm_iterations=tuple(lm_it),
            )
        )
    return records, engagements[0][2]


def summarise_sequences(
    figure: PaperFigure, records: Sequence[SequenceRecord], config: ReproduceConfig
) -> SequenceSummary:
    tol = config.tolerance_mm

    def errors(method: str, first_only: bool) -> list[float]:
        out = []
        for r in records:
            est = r.tr_estimates_mm if method == "tr" else r.lm_estimates_mm
            pairs = list(zip(est, r.kiss_true_mm, strict=True))
            out += [e - k for e, k in (pairs[:1] if first_only else pairs)]
        return out

    def iters(method: str, first_only: bool) -> list[int]:
        out: list[int] = []
        for r in records:
            its = r.tr_iterations if method == "tr" else r.lm_iterations
            out += list(its[:1] if first_only else its)
        return out

    return SequenceSummary(
        figure=figure,
        records=tuple(records),
        tr=method_stats(errors("tr", False), iters("tr", False), tol),
        lm=method_stats(errors("lm", False), iters("lm", False), tol),
        tr_after_first=method_stats(errors("tr", True), iters("tr", True), tol),
        lm_after_first=method_stats(errors("lm", True), iters("lm", True), tol),
    )


# ------------------------------------------------------------------------ LM iterates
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
    baseline = _lm(data, start_mm, config).estimate_mm
    if abs(baseline - final) > 1e-9:
        raise ValueError(
            f"lm_iterates_mm: trace ends at {final!r} mm but lm_kisspoint gives {baseline!r} mm"
        )
    return tuple(points)


# ------------------------------------------------------------------------------ figures
def _new_figure(nrows: int, ncols: int, size: tuple[float, float]) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)  # the Agg backend, no pyplot state
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _bounds(ax: Any, config: ReproduceConfig) -> None:
    for b in config.starts_mm:
        ax.axhline(b, color="0.6", linewidth=0.8, linestyle=(0, (1, 3)))


def figure_info(fig: Figure, name: str) -> FigureInfo:
    """Title and axes of a Figure (what a reader sees), for the result and the tests."""
    title = fig.get_suptitle()
    axes = []
    for ax in fig.axes:
        legend = ax.get_legend()
        labels = tuple(t.get_text() for t in legend.get_texts()) if legend else ()
        axes.append(AxisInfo(ax.get_title(), ax.get_xlabel(), ax.get_ylabel(), labels))
    legend = tuple(t.get_text() for leg in fig.legends for t in leg.get_texts())
    return FigureInfo(name, title, tuple(axes), legend)


def _integer_ticks(ax: Any) -> None:
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _summary_text(label: str, tr: MethodStats, lm: MethodStats) -> str:
    return (
        f"{label}:\nTR failures {tr.failures}/{tr.n}, RMSE {tr.rmse_mm:.4f} mm\n"
        f"LM failures {lm.failures}/{lm.n}, RMSE {lm.rmse_mm:.4f} mm"
    )


def _annotate(ax: Any, text: str) -> None:
    ax.text(
        0.99,
        0.03,
        text,
        transform=ax.transAxes,
        fontsize=7,
        va="bottom",
        ha="right",
        bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"},
    )


def plot_fig1(
    batch: SettingBatch,
    data: Sequence[tuple[float, float, EngagementData]],
    config: ReproduceConfig,
) -> Figure:
    """Fig. 1: kiss-point estimate versus iteration, TR and LM side by side, both starts.

    The first `figure_engagements` slip phases of the batch, each from both bounds; the truth of
    each as a dotted line of its colour; the whole batch's failures and RMSE in a box.
    """
    setting = batch.figure.setting
    fig, axes = _new_figure(1, 2, (12.0, 5.6))
    ax_tr, ax_lm = axes[0]
    n = min(config.figure_engagements, len(data))
    for i in range(n):
        kiss, _, d = data[i]
        colour = f"C{i % 10}"
        for start, style in zip(config.starts_mm, ("-o", "--s"), strict=True):
            hist = next(r.tr_history_mm for r in batch.runs if r.trial == i and r.start_mm == start)
            label = f"engagement {i + 1}, start {start:g} mm"
            ax_tr.plot(range(len(hist)), hist, style, color=colour, markersize=3, label=label)
            lm_hist = lm_iterates_mm(d, start, config)
            ax_lm.plot(range(len(lm_hist)), lm_hist, style, color=colour, markersize=3)
        for ax in (ax_tr, ax_lm):
            ax.axhline(kiss, color=colour, linewidth=0.9, linestyle=":")
    ax_tr.plot([], [], ":", color="k", label="truth (dotted, colour of its engagement)")
    for ax, title, xlabel in (
        (ax_tr, "proposed trust-region method (17)-(20)", "iteration k (subproblems (19)) [-]"),
        (ax_lm, "Levenberg-Marquardt baseline", "iteration k (Jacobian evaluations) [-]"),
    ):
        _bounds(ax, config)
        _integer_ticks(ax)
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("kiss-point estimate x_cnt [mm]")
        ax.grid(True, alpha=0.3)
    ax_lm.sharey(ax_tr)
    _annotate(ax_lm, _summary_text(f"whole batch ({batch.tr.n} runs)", batch.tr, batch.lm))
    handles, labels = ax_tr.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=4)
    fig.suptitle(
        f"Fig. {batch.figure.number}: kiss-point estimate vs. iterations, torque-estimate noise "
        f"variance {setting.torque_noise_var_nm2:g} N^2 m^2, worst-case starts at the bounds"
    )
    fig.tight_layout(rect=(0.0, 0.14, 1.0, 1.0))
    return fig


def plot_sequence_figure(
    summary: SequenceSummary,
    first_engagement: EngagementData,
    config: ReproduceConfig,
) -> Figure:
    """Figs. 2, 3: (a) iterations in engagement 1, (b) estimate across the engagements (real
    scale), (c) its error against the truth, zoomed to +-5 tolerance_mm (points beyond drawn at
    the edge as triangles). Sequence 0, both starts; the batch's figures in a box."""
    figure = summary.figure
    setting = figure.setting
    records = [r for r in summary.records if r.sequence == 0]
    fig, axes = _new_figure(3, 1, (10.0, 11.5))
    ax_it, ax_seq, ax_err = axes[:, 0]
    kiss = records[0].kiss_true_mm[0]
    colours = ("C0", "C3")
    for start, colour in zip(config.starts_mm, colours, strict=True):
        tr = _tr(first_engagement, start, config)
        lm_hist = lm_iterates_mm(first_engagement, start, config)
        ax_it.plot(
            range(len(tr.history_mm)),
            tr.history_mm,
            "-o",
            color=colour,
            markersize=3,
            label=f"trust region, start {start:g} mm",
        )
        ax_it.plot(
            range(len(lm_hist)),
            lm_hist,
            "--s",
            color=colour,
            markersize=3,
            label=f"Levenberg-Marquardt, start {start:g} mm",
        )
    ax_it.axhline(kiss, color="k", linestyle=":", linewidth=1.0, label="truth")
    _bounds(ax_it, config)
    _integer_ticks(ax_it)
    ax_it.set_title("(a) engagement 1: one identification run on the whole slip phase")
    ax_it.set_xlabel("iteration k (TR: subproblems (19); LM: Jacobian evaluations) [-]")
    ax_it.set_ylabel("kiss-point estimate x_cnt [mm]")
    ax_it.grid(True, alpha=0.3)
    ax_it.legend(fontsize=7, loc="upper right")

    n = len(records[0].kiss_true_mm)
    eng = np.arange(n + 1)
    limit = 5.0 * config.tolerance_mm
    for rec, colour in zip(records, colours, strict=True):
        for est, style, name in (
            (rec.tr_estimates_mm, "-o", "trust region (Algorithm 1, streaming)"),
            (rec.lm_estimates_mm, "--s", "Levenberg-Marquardt (warm-started)"),
        ):
            label = f"{name}, start {rec.start_mm:g} mm"
            ax_seq.plot(eng, (rec.start_mm, *est), style, color=colour, markersize=3, label=label)
            err = np.asarray(est) - np.asarray(rec.kiss_true_mm)
            ax_err.plot(
                eng[1:], np.clip(err, -limit, limit), style, color=colour, markersize=3, label=label
            )
            off = np.abs(err) > limit
            if np.any(off):
                ax_err.plot(
                    eng[1:][off],
                    np.sign(err[off]) * limit,
                    "^" if style.startswith("-") else "v",
                    color=colour,
                    markersize=8,
                    linestyle="none",
                )
    ax_seq.step(
        np.arange(1, n + 1),
        records[0].kiss_true_mm,
        "k:",
        where="mid",
        linewidth=1.2,
        label="truth",
    )
    _bounds(ax_seq, config)
    ax_seq.set_title("(b) estimate after each engagement, warm-started from the previous one")
    ax_seq.set_ylabel("kiss-point estimate x_cnt [mm]")
    ax_seq.legend(fontsize=7, loc="upper right")
    ax_err.axhline(0.0, color="k", linestyle=":", linewidth=1.2, label="truth (error 0)")
    ax_err.axhspan(-config.tolerance_mm, config.tolerance_mm, color="0.85", alpha=0.5)
    ax_err.set_ylim(-1.1 * limit, 1.1 * limit)
    ax_err.set_title(
        f"(c) error of (b), band +-{config.tolerance_mm:g} mm, triangles: beyond +-{limit:g} mm"
    )
    ax_err.set_ylabel("estimate - truth [mm]")
    _annotate(
        ax_err,
        _summary_text(
            f"all {summary.tr.n} engagement ends of {config.sequences} sequences x 2 starts",
            summary.tr,
            summary.lm,
        ),
    )
    for ax in (ax_seq, ax_err):
        ax.set_xlabel("engagement [-] (0 = worst-case initial value)")
        ax.set_xlim(-0.3, n + 0.3)
        _integer_ticks(ax)
        ax.grid(True, alpha=0.3)
    noise = []
    if setting.torque_noise_var_nm2 > 0:
        noise.append(f"torque-estimate noise {setting.torque_noise_var_nm2:g} N^2 m^2")
    if setting.xcls_noise_var_mm2 > 0:
        noise.append(f"x_cls noise {setting.xcls_noise_var_mm2:g} mm^2")
    fig.suptitle(
        f"Fig. {figure.number}: kiss-point estimate across engagements, " + ", ".join(noise)
    )
    fig.tight_layout()
    return fig


def _save(fig: Figure, path: Path) -> FigureInfo:
    info = figure_info(fig, path.name)
    fig.savefig(path, dpi=110)
    return info


# -------------------------------------------------------------------------- closed loop
SIGNALS_FIG5 = (
    ("TCU_ControlStatus", "ClutchTorqueSetpoint"),
    ("TCU_ControlStatus", "ClutchTorqueEstimate"),
    ("ECU_EngineStatus", "EngineTorqueActual"),
)
SIGNALS_FIG6 = (
    ("ECU_EngineStatus", "EngineSpeed"),
    ("PLANT_Driveline", "ClutchSpeed"),
    ("TCU_ControlStatus", "ClutchSpeedRef"),
)


def run_closed_loop(out_dir: Path, config: ReproduceConfig) -> ClosedLoopResult:
    """The closed-loop launch of Figs. 5, 6 into out_dir/closed_loop (or why it was not run)."""
    if config.skip_closed_loop:
        return ClosedLoopResult(
            "skipped", "skipped on request (--skip-closed-loop)", config.scenario
        )
    if importlib.util.find_spec(TCU_APP_MODULE) is None:
        return ClosedLoopResult(
            "skipped",
            f"the TCU firmware ({TCU_APP_MODULE.replace('.', '/')}.py) is not present yet",
            config.scenario,
        )
    from hil.protocol import Protocol
    from hil.report import load_trace, write_report
    from hil.run import simulate
    from hil.scenario import load_scenario

    run_dir = out_dir / "closed_loop"
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        scenario = load_scenario(config.scenario)
        sim = simulate(scenario, run_dir, seed=config.seed)
        metrics = write_report(run_dir)
        trace = load_trace(run_dir / "bus.log", Protocol())
    except Exception as exc:  # noqa: BLE001 - reported in the table and by the CLI's exit status
        return ClosedLoopResult(
            "failed", f"{type(exc).__name__}: {exc}", config.scenario, run_dir=str(run_dir)
        )
    copied = []
    for src, dst in (("torques.png", "fig5_torques.png"), ("speeds.png", "fig6_speeds.png")):
        if (run_dir / src).is_file():
            shutil.copyfile(run_dir / src, out_dir / dst)
            copied.append(dst)
    samples = {f"{m}.{s}": int(len(trace.get(m, s)[1])) for m, s in (*SIGNALS_FIG5, *SIGNALS_FIG6)}
    _, kiss_est = trace.get("TCU_IdentStatus", "KissPointEstimate")
    return ClosedLoopResult(
        "ok",
        f"{scenario.name}: {sim.steps} steps, seed {config.seed}",
        config.scenario,
        run_dir=str(run_dir),
        metrics=metrics,
        figures=tuple(copied),
        signal_samples=samples,
        steps=sim.steps,
        wall_s=sim.wall_s,
        kisspoint_initial_mm=float(kiss_est[0]) if len(kiss_est) else None,
    )


# ------------------------------------------------------------------------------ verdicts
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


# ---------------------------------------------------------------------------- the table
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


def _closed_loop_rows(closed: ClosedLoopResult, config: ReproduceConfig) -> list[TableRow]:
    items = (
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
    if closed.status != "ok" or closed.metrics is None:
        verdict = "not run" if closed.status == "skipped" else "differs"
        why = "" if closed.status == "skipped" else "the closed-loop run failed"
        return [
            TableRow(i, p, f"{closed.status}: {closed.message}", verdict, why) for i, p in items
        ]
    m = closed.metrics
    rows = []
    t_eng = m.get("engagement_time_s")
    locked = bool(m.get("lockup_reached"))
    rows.append(
        TableRow(
            items[0][0],
            items[0][1],
            f"lock-up reached: {locked}; engagement time "
            + ("n/a" if t_eng is None else f"{t_eng:.2f} s")
            + (
                ""
                if m.get("lockup_slip_accel_rad_s2") is None
                else f"; slip acceleration at lock-up {m['lockup_slip_accel_rad_s2']:.1f} rad/s^2"
            ),
            "agrees" if locked else "differs",
            "lock-up reached; the paper gives no number for the time or the comfort"
            if locked
            else "no lock-up",
        )
    )
    stalled = m.get("stalled")
    w_min = m.get("min_engine_speed_rad_s")
    ok = stalled is False and w_min is not None and w_min >= 60.0
    rows.append(
        TableRow(
            items[1][0],
            items[1][1],
            f"stalled: {stalled}; min engine speed "
            + ("n/a" if w_min is None else f"{w_min:.1f} rad/s"),
            "agrees" if ok else "differs",
            "no stall, engine speed stayed >= 60 rad/s"
            if ok
            else "stall or engine speed below 60 rad/s",
        )
    )
    err = m.get("kisspoint_error_mm")
    ok = err is not None and abs(err) <= config.tolerance_mm
    rows.append(
        TableRow(
            items[2][0],
            items[2][1],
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
            ),
            "agrees" if ok else "differs",
            f"|error| <= {config.tolerance_mm:g} mm"
            if ok
            else f"|error| > {config.tolerance_mm:g} mm or no estimate",
        )
    )
    samples = closed.signal_samples or {}
    missing = [k for k, v in samples.items() if v == 0]
    rows.append(
        TableRow(
            items[3][0],
            items[3][1],
            ", ".join(f"{k.split('.')[1]}: {v} samples" for k, v in samples.items()),
            "agrees" if not missing else "differs",
            "every signal logged" if not missing else "not logged: " + ", ".join(missing),
        )
    )
    return rows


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


# ------------------------------------------------------------------------------- driver
def reproduce(
    out_dir: str | Path,
    *,
    trials: int = 50,
    seed: int = 2019,
    sequences: int = 10,
    engagements: int = 12,
    skip_closed_loop: bool = False,
    config: ReproduceConfig | None = None,
) -> ReproduceResult:
    """Regenerate Figs. 1-3 (and 5-6 from a closed-loop launch) and the table into out_dir.

    `config` replaces every other keyword argument when given.
    """
    if config is None:
        config = ReproduceConfig(
            trials=trials,
            seed=seed,
            sequences=sequences,
            engagements=engagements,
            skip_closed_loop=skip_closed_loop,
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # Outputs of an earlier closed-loop run must not pass for this run's.
    for stale in ("fig5_torques.png", "fig6_speeds.png"):
        (out / stale).unlink(missing_ok=True)
    if (out / "closed_loop").is_dir():
        shutil.rmtree(out / "closed_loop")

    batches, batch_data = [], []
    for i, figure in enumerate(PAPER_FIGURES):
        data = engagement_batch(i, config)
        batch_data.append(data)
        batches.append(summarise_batch(figure, identify_batch(data, config), config))
    seq_summaries, first_engagements = [], []
    for i, figure in enumerate(PAPER_FIGURES):
        records: list[SequenceRecord] = []
        first = None
        for j in range(config.sequences):
            recs, first_data = run_sequence(i, j, config)
            records += recs
            first = first_data if j == 0 else first
        seq_summaries.append(summarise_sequences(figure, records, config))
        first_engagements.append(first)

    figures = [_save(plot_fig1(batches[0], batch_data[0], config), out / "fig1_iterations.png")]
    for i in (1, 2):
        fig = plot_sequence_figure(seq_summaries[i], first_engagements[i], config)
        figures.append(_save(fig, out / f"fig{i + 1}_engagements.png"))

    closed = run_closed_loop(out, config)
    table = build_table(batches, seq_summaries, closed, config)
    files = [f.name for f in figures] + list(closed.figures)
    if closed.run_dir is not None:
        files.append("closed_loop/")
    files += ["results.md", "results.json"]
    result = ReproduceResult(
        out_dir=out,
        config=config,
        batches=tuple(batches),
        sequences=tuple(seq_summaries),
        closed_loop=closed,
        figures=tuple(figures),
        table=tuple(table),
        files=tuple(files),
    )
    (out / "results.md").write_text(render_markdown(result))
    (out / "results.json").write_text(
        json.dumps(results_json(result), indent=2, allow_nan=False) + "\n"
    )
    return result
