"""`hil reproduce`: regenerate the paper's results (section 5, Figs. 1-3, 5, 6) into a folder.

What is computed (everything seeded; one seed fixes every number):

- A batch per noise setting of `hil.paper.identdata.PAPER_NOISE_SETTINGS` (Fig. 1:
  torque-estimate noise variance 4.0943 N^2 m^2; Fig. 2: x_cls noise 0.002 mm^2; Fig. 3:
  2.031 N^2 m^2 and 0.001 mm^2): `trials` synthetic slip phases, each identified from both
  worst-case starts (the bounds l_lo and l_up of (17)) by the firmware's trust-region method
  (`trust_region_kisspoint`, one run on the whole slip phase), by Algorithm 1 as written
  (`hil.paper.algorithm1`: no zero-gradient probe, no additions) and by the Levenberg-Marquardt
  baseline (`lm_kisspoint`) on the same data. Measured: iterations (TR, A1: subproblems (19);
  LM: Jacobian evaluations), the error of the final estimate against the truth (RMSE) and
  failures (|error| > tolerance_mm); the paper's "better than LM" is tested on TR and on A1.
- Sequences of `engagements` launches per setting (Algorithm 1's joint structure): the
  streaming `KissPointIdentifier` (sliding window, one TR run per slot) keeps its estimate from
  one engagement to the next (`reset_window` between engagements); A1 and LM are warm-started
  from their own previous estimate; all start the first engagement at a bound. The true
  kiss-point is constant within a sequence by default (the paper: "average value of them are
  considered"); `drift_mm_per_engagement` adds a wear-like drift.
- The closed-loop launch (Figs. 5, 6): `hil.run.sim.simulate` on the `launch_flat` scenario, then
  `hil.analysis.report.write_report` (metrics.json, torques.png, speeds.png from the bus log) and the
  figures' quantities measured on the decoded log (`hil.paper.launch_rows`). Skipped, with the
  reason in the table, when the TCU firmware (`firmware_sim/tcu/app.py`) is not there or when
  asked to.

Seeding (so anyone can regenerate one number by hand): `hil.paper.batches`.

The parts: `config` (the paper's figures, `ReproduceConfig`), `records` (results), `algorithm1`
(Algorithm 1 as written), `batches` (TR, A1, LM), `figures` (Figs. 1-3), `launch` and
`launch_rows` (the closed loop of Figs. 5, 6 and its rows), `table` (verdicts, rows),
`results_md` (results.md, results.json); this module runs them in order.

Files written to the output folder: ``fig1_iterations.png``, ``fig2_engagements.png``,
``fig3_engagements.png``, ``fig5_torques.png`` and ``fig6_speeds.png`` (copies of the closed-loop
report's figures), ``closed_loop/`` (the run folder: bus.log, metrics.json, ...),
``results.md`` (the comparison table) and ``results.json`` (every number, per run).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from hil.paper.batches import (
    engagement_batch,
    identify_batch,
    run_sequence,
    summarise_batch,
    summarise_sequences,
)
from hil.paper.config import PAPER_FIGURES, ReproduceConfig
from hil.paper.figures import plot_fig1, plot_sequence_figure, save_figure
from hil.paper.launch import run_launch_figs_5_6
from hil.paper.records import ReproduceResult, SequenceRecord
from hil.paper.results_md import render_markdown, results_json
from hil.paper.table import build_table

__all__ = ["reproduce"]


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
        firsts = []
        for j in range(config.sequences):
            recs, first_data = run_sequence(i, j, config)
            records += recs
            firsts.append(first_data)
        seq_summaries.append(summarise_sequences(figure, records, config))
        first_engagements.append(firsts)

    figures = [
        save_figure(plot_fig1(batches[0], batch_data[0], config), out / "fig1_iterations.png")
    ]
    for i in (1, 2):
        fig = plot_sequence_figure(seq_summaries[i], first_engagements[i], config)
        figures.append(save_figure(fig, out / f"fig{i + 1}_engagements.png"))

    closed = run_launch_figs_5_6(out, config)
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
