"""The figures of the identification batches: Fig. 1 (estimate vs. iteration) and Figs. 2, 3
(estimate across engagements), drawn on matplotlib's Agg canvas (no pyplot state).

Three methods: the firmware's trust region (TR), Algorithm 1 as written (A1) and
Levenberg-Marquardt (LM)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from hil.paper.batches import identify_a1, identify_tr, lm_iterates_mm
from hil.paper.config import ReproduceConfig
from hil.paper.identdata import EngagementData
from hil.paper.records import (
    AxisInfo,
    FigureInfo,
    MethodStats,
    SequenceRecord,
    SequenceSummary,
    SettingBatch,
)

__all__ = ["figure_info", "plot_fig1", "plot_sequence_figure", "save_figure"]

_START_COLOURS = ("C0", "C3")  # Figs. 2, 3: one colour per worst-case start
_METHODS = (  # key, name, line style, colour in panel (c)
    ("tr", "firmware trust region", "-o", "C0"),
    ("a1", "Algorithm 1 as written", "-.^", "C2"),
    ("lm", "Levenberg-Marquardt", "--s", "C3"),
)
_ERROR_FLOOR_MM = 1e-5  # |error| drawn at least this on the log scale of panel (c)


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
        ax_legend = ax.get_legend()
        labels = tuple(t.get_text() for t in ax_legend.get_texts()) if ax_legend else ()
        axes.append(AxisInfo(ax.get_title(), ax.get_xlabel(), ax.get_ylabel(), labels))
    legend = tuple(t.get_text() for leg in fig.legends for t in leg.get_texts())
    return FigureInfo(name, title, tuple(axes), legend)


def _integer_ticks(ax: Any) -> None:
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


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
    """Fig. 1: kiss-point estimate versus iteration, TR, A1 and LM side by side, both starts.

    The first `figure_engagements` slip phases of the batch (the last replaced by the first one
    with a flat start, if none of them has one), each from both bounds; the truth of each as a
    dotted line of its colour; the whole batch's failures and RMSE in a box.
    """
    setting = batch.figure.setting
    fig, axes = _new_figure(1, 3, (16.0, 5.6))
    ax_tr, ax_a1, ax_lm = axes[0]
    for slot, i in enumerate(_fig1_trials(batch, min(config.figure_engagements, len(data)))):
        kiss, _, d = data[i]
        colour = f"C{slot % 10}"
        for start, style in zip(config.starts_mm, ("-o", "--s"), strict=True):
            run = next(r for r in batch.runs if r.trial == i and r.start_mm == start)
            label = f"engagement {i + 1}, start {start:g} mm"
            for ax, hist in (
                (ax_tr, run.tr_history_mm),
                (ax_a1, run.a1_history_mm),
                (ax_lm, lm_iterates_mm(d, start, config)),
            ):
                _iterates(ax, hist, style, colour, label if ax is ax_tr else None)
        for ax in (ax_tr, ax_a1, ax_lm):
            ax.axhline(kiss, color=colour, linewidth=0.9, linestyle=":")
    ax_tr.plot([], [], ":", color="k", label="truth (dotted, colour of its engagement)")
    ax_tr.plot([], [], **_STUCK, color="k", label=_STUCK_LABEL)
    for ax, title, xlabel in (
        (ax_tr, "firmware trust region (17)-(20) + probe", "iteration k (subproblems (19)) [-]"),
        (ax_a1, "Algorithm 1 as written (17)-(20)", "iteration k (subproblems (19)) [-]"),
        (ax_lm, "Levenberg-Marquardt baseline", "iteration k (Jacobian evaluations) [-]"),
    ):
        _bounds(ax, config)
        _integer_ticks(ax)
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("kiss-point estimate x_cnt [mm]")
        ax.grid(True, alpha=0.3)
    ax_a1.sharey(ax_tr)
    ax_lm.sharey(ax_tr)
    _annotate(ax_tr, _method_text("TR", batch.tr))
    _annotate(ax_a1, _method_text("A1", batch.a1))
    _annotate(ax_lm, _method_text("LM", batch.lm))
    handles, labels = ax_tr.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=4)
    fig.suptitle(
        f"Fig. {batch.figure.number}: kiss-point estimate vs. iterations, torque-estimate noise "
        f"variance {setting.torque_noise_var_nm2:g} N^2 m^2, worst-case starts at the bounds"
    )
    fig.tight_layout(rect=(0.0, 0.14, 1.0, 1.0))
    return fig


_STUCK = {"marker": "X", "markersize": 11, "fillstyle": "none", "linestyle": "none"}
_STUCK_LABEL = "X: never leaves its start (flat objective)"


def _iterates(ax: Any, hist: Sequence[float], style: str, colour: str, label: str | None) -> None:
    """The iterates of one run; a run that never leaves its start also gets a large X."""
    ax.plot(range(len(hist)), hist, style, color=colour, markersize=3, label=label)
    if all(h == hist[0] for h in hist):
        ax.plot([0], [hist[0]], **_STUCK, color=colour)


def _fig1_trials(batch: SettingBatch, n: int) -> list[int]:
    """The trials of Fig. 1: the first n, with a flat start among them when the batch has one."""
    trials = list(range(n))
    flat = [r.trial for r in batch.runs if r.start_flat]
    if flat and not any(r.start_flat for r in batch.runs if r.trial in trials):
        trials[-1] = flat[0]
    return trials


def _method_text(name: str, stats: MethodStats) -> str:
    return f"whole batch ({stats.n} runs), {name}:\nfailures {stats.failures}/{stats.n}, RMSE {stats.rmse_mm:.4f} mm"


def _shown_sequence(summary: SequenceSummary, config: ReproduceConfig) -> int:
    """The first sequence in which LM fails (|error| > tolerance) after some engagement, else 0."""
    for rec in summary.records:
        errors = np.abs(np.asarray(rec.lm_estimates_mm) - np.asarray(rec.kiss_true_mm))
        if np.any(errors > config.tolerance_mm):
            return rec.sequence
    return 0


def plot_sequence_figure(
    summary: SequenceSummary,
    first_engagements: Sequence[EngagementData],
    config: ReproduceConfig,
) -> Figure:
    """Figs. 2, 3: (a) iterations in engagement 1 and (b) the estimate across the engagements
    (real scale) of the first sequence in which LM fails (sequence 0 if none does), both
    starts; (c) |estimate - truth| after every engagement of every sequence and start on a log
    scale, one column per method, failures (> tolerance_mm) marked. first_engagements: the
    first engagement's data of each sequence."""
    figure = summary.figure
    setting = figure.setting
    shown = _shown_sequence(summary, config)
    records = [r for r in summary.records if r.sequence == shown]
    fig, axes = _new_figure(3, 1, (10.0, 12.5))
    ax_it, ax_seq, ax_err = axes[:, 0]
    _plot_first_engagement(ax_it, first_engagements[shown], records[0].kiss_true_mm[0], config)
    ax_it.set_title(f"(a) sequence {shown}, engagement 1: one run on the whole slip phase")
    _plot_engagements(ax_seq, records, config)
    ax_seq.set_title(
        f"(b) sequence {shown}"
        + (" (the first with an LM failure)" if shown or _lm_fails(records, config) else "")
        + ": estimate after each engagement, warm-started from the previous one"
    )
    _plot_errors(ax_err, summary, config)
    _annotate(
        ax_err,
        f"all {summary.tr.n} engagement ends of {config.sequences} sequences x 2 starts:\n"
        + "\n".join(
            f"{key.upper()} failures {s.failures}/{s.n}, RMSE {s.rmse_mm:.4f} mm"
            for key, s in (("tr", summary.tr), ("a1", summary.a1), ("lm", summary.lm))
        ),
    )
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


def _lm_fails(records: Sequence[SequenceRecord], config: ReproduceConfig) -> bool:
    return any(
        abs(e - k) > config.tolerance_mm
        for r in records
        for e, k in zip(r.lm_estimates_mm, r.kiss_true_mm, strict=True)
    )


def _plot_first_engagement(
    ax: Any, data: EngagementData, kiss_mm: float, config: ReproduceConfig
) -> None:
    """Panel (a): the TR, A1 and LM iterates on engagement 1 from both starts."""
    for start, colour in zip(config.starts_mm, _START_COLOURS, strict=True):
        histories = {
            "tr": identify_tr(data, start, config).history_mm,
            "a1": identify_a1(data, start, config).history_mm,
            "lm": lm_iterates_mm(data, start, config),
        }
        for key, name, style, _ in _METHODS:
            _iterates(ax, histories[key], style, colour, f"{name}, start {start:g} mm")
    ax.axhline(kiss_mm, color="k", linestyle=":", linewidth=1.0, label="truth")
    ax.plot([], [], **_STUCK, color="k", label=_STUCK_LABEL)
    _bounds(ax, config)
    _integer_ticks(ax)
    ax.set_xlabel("iteration k (TR, A1: subproblems (19); LM: Jacobian evaluations) [-]")
    ax.set_ylabel("kiss-point estimate x_cnt [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")


def _plot_engagements(
    ax_seq: Any, records: Sequence[SequenceRecord], config: ReproduceConfig
) -> None:
    """Panel (b): the estimate after each engagement of one sequence, both starts; failures
    (|error| > tolerance_mm) ringed in black."""
    n = len(records[0].kiss_true_mm)
    eng = np.arange(n + 1)
    for rec, colour in zip(records, _START_COLOURS, strict=True):
        for key, name, style, _ in _METHODS:
            est = np.asarray(getattr(rec, f"{key}_estimates_mm"))
            label = f"{name}, start {rec.start_mm:g} mm"
            ax_seq.plot(eng, (rec.start_mm, *est), style, color=colour, markersize=3, label=label)
            off = np.abs(est - np.asarray(rec.kiss_true_mm)) > config.tolerance_mm
            ax_seq.plot(
                eng[1:][off],
                est[off],
                "o",
                color="k",
                fillstyle="none",
                markersize=10,
                linestyle="none",
            )
    ax_seq.plot(
        [], [], "o", color="k", fillstyle="none", label=f"failure (> {config.tolerance_mm:g} mm)"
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
    ax_seq.set_ylabel("kiss-point estimate x_cnt [mm]")
    ax_seq.set_xlabel("engagement [-] (0 = worst-case initial value)")
    ax_seq.set_xlim(-0.3, n + 0.3)
    _integer_ticks(ax_seq)
    ax_seq.grid(True, alpha=0.3)
    ax_seq.legend(fontsize=7, loc="upper right", ncol=2)


def _plot_errors(ax: Any, summary: SequenceSummary, config: ReproduceConfig) -> None:
    """Panel (c): |error| after every engagement of every sequence and start, log scale; each
    method in its own column beside the engagement, failures as large crosses."""
    n = len(summary.records[0].kiss_true_mm)
    tol = config.tolerance_mm
    for offset, (key, name, _, colour) in zip((-0.25, 0.0, 0.25), _METHODS, strict=True):
        eng, err = [], []
        for rec in summary.records:
            e = np.abs(np.asarray(getattr(rec, f"{key}_estimates_mm")) - rec.kiss_true_mm)
            eng += list(np.arange(1, n + 1) + offset)
            err += list(e)
        eng_a, err_a = np.asarray(eng), np.maximum(np.asarray(err), _ERROR_FLOOR_MM)
        fails = err_a > tol
        ax.plot(eng_a[~fails], err_a[~fails], ".", color=colour, alpha=0.5, label=name)
        ax.plot(
            eng_a[fails],
            err_a[fails],
            "X",
            color=colour,
            markeredgecolor="k",
            markersize=9,
            linestyle="none",
            label=f"{name}: {int(np.sum(fails))} failures",
        )
    ax.axhline(tol, color="k", linestyle="--", linewidth=1.0, label=f"tolerance {tol:g} mm")
    ax.set_yscale("log")
    ax.set_title(
        f"(c) |estimate - truth| after each engagement, all {config.sequences} sequences x 2 "
        "starts (log scale)"
    )
    ax.set_ylabel("|estimate - truth| [mm]")
    ax.set_xlabel("engagement [-] (columns: TR, A1, LM)")
    ax.set_xlim(0.5, n + 0.5)
    _integer_ticks(ax)
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper right", ncol=2)


def save_figure(fig: Figure, path: Path) -> FigureInfo:
    """Write `fig` as a PNG to `path`; what it shows (`figure_info`)."""
    info = figure_info(fig, path.name)
    fig.savefig(path, dpi=110)
    return info
