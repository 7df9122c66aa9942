"""The figures of the identification batches: Fig. 1 (estimate vs. iteration) and Figs. 2, 3
(estimate across engagements), drawn on matplotlib's Agg canvas (no pyplot state)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from hil.paper.batches import identify_tr, lm_iterates_mm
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
    _plot_first_engagement(ax_it, first_engagement, records[0].kiss_true_mm[0], config)
    _plot_engagements(ax_seq, ax_err, records, config)
    _annotate(
        ax_err,
        _summary_text(
            f"all {summary.tr.n} engagement ends of {config.sequences} sequences x 2 starts",
            summary.tr,
            summary.lm,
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


def _plot_first_engagement(
    ax: Any, data: EngagementData, kiss_mm: float, config: ReproduceConfig
) -> None:
    """Panel (a): the TR and LM iterates on engagement 1 from both starts."""
    for start, colour in zip(config.starts_mm, _START_COLOURS, strict=True):
        tr = identify_tr(data, start, config)
        lm_hist = lm_iterates_mm(data, start, config)
        ax.plot(
            range(len(tr.history_mm)),
            tr.history_mm,
            "-o",
            color=colour,
            markersize=3,
            label=f"trust region, start {start:g} mm",
        )
        ax.plot(
            range(len(lm_hist)),
            lm_hist,
            "--s",
            color=colour,
            markersize=3,
            label=f"Levenberg-Marquardt, start {start:g} mm",
        )
    ax.axhline(kiss_mm, color="k", linestyle=":", linewidth=1.0, label="truth")
    _bounds(ax, config)
    _integer_ticks(ax)
    ax.set_title("(a) engagement 1: one identification run on the whole slip phase")
    ax.set_xlabel("iteration k (TR: subproblems (19); LM: Jacobian evaluations) [-]")
    ax.set_ylabel("kiss-point estimate x_cnt [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")


def _plot_engagements(
    ax_seq: Any, ax_err: Any, records: Sequence[SequenceRecord], config: ReproduceConfig
) -> None:
    """Panels (b) and (c): the estimate after each engagement and its error, both starts."""
    n = len(records[0].kiss_true_mm)
    eng = np.arange(n + 1)
    limit = 5.0 * config.tolerance_mm
    for rec, colour in zip(records, _START_COLOURS, strict=True):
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
    for ax in (ax_seq, ax_err):
        ax.set_xlabel("engagement [-] (0 = worst-case initial value)")
        ax.set_xlim(-0.3, n + 0.3)
        _integer_ticks(ax)
        ax.grid(True, alpha=0.3)


def save_figure(fig: Figure, path: Path) -> FigureInfo:
    """Write `fig` as a PNG to `path`; what it shows (`figure_info`)."""
    info = figure_info(fig, path.name)
    fig.savefig(path, dpi=110)
    return info
