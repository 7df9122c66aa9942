"""`hil reproduce`: files, figures (titles, axes, decodable PNGs), the table, and the numbers of
results.json against an independent recomputation from the documented seeding."""

from __future__ import annotations

import importlib.util
import json
import math
import re

import matplotlib.image
import numpy as np
import pytest

from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.kisspoint import IdentParams, trust_region_kisspoint
from hil.analysis.report import load_trace
from hil.cli import main
from hil.paper import launch
from hil.paper.algorithm1 import RADIUS_CHOICES, algorithm1_kisspoint
from hil.paper.batches import lm_iterates_mm
from hil.paper.config import ReproduceConfig
from hil.paper.identdata import PAPER_NOISE_SETTINGS, make_engagement_data
from hil.paper.kisspoint_lm import lm_kisspoint
from hil.paper.launch_rows import QUANTITY_ITEMS
from hil.paper.records import MethodStats, ReproduceResult
from hil.paper.reproduce import reproduce
from hil.paper.table import build_table, comparison_verdict, iterations_verdict
from hil.protocol import Protocol

pytestmark = pytest.mark.slow

SEED = 11
CONFIG = ReproduceConfig(
    trials=6, seed=SEED, sequences=2, engagements=4, figure_engagements=3, skip_closed_loop=True
)
FIGURES = ("fig1_iterations.png", "fig2_engagements.png", "fig3_engagements.png")
CLOSED_LOOP_ROWS = 4 + len(QUANTITY_ITEMS)
VERDICTS = ("agrees", "differs", "not run", "not stated")
ITERATION_VERDICT = re.compile(
    r"^(fewer than|as many as|more than) the paper \((\d+)-(\d+) vs (\d+)\)"
    r"(; (\d+)/(\d+) runs fail)?(; not converged in every run)?$"
)


@pytest.fixture(scope="module")
def result(tmp_path_factory) -> ReproduceResult:
    return reproduce(tmp_path_factory.mktemp("reproduce") / "out", config=CONFIG)


def test_the_folder_holds_the_figures_the_table_and_the_json(result):
    out = result.out_dir
    for name in (*FIGURES, "results.md", "results.json"):
        assert (out / name).is_file(), name
    assert set(result.files) == {*FIGURES, "results.md", "results.json"}
    for name in FIGURES:
        image = matplotlib.image.imread(out / name)  # decodes the PNG
        assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 600, name
        assert float(np.std(image[..., :3])) > 0.01, f"{name} is blank"
    data = json.loads((out / "results.json").read_text())
    assert data["config"]["trials"] == CONFIG.trials and data["config"]["seed"] == SEED
    assert [b["figure"]["number"] for b in data["batches"]] == [1, 2, 3]
    assert len(data["batches"][0]["runs"]) == 2 * CONFIG.trials  # both bound starts


def test_figures_have_the_papers_titles_noise_levels_and_labelled_axes(result):
    infos = {f.name: f for f in result.figures}
    assert set(infos) == set(FIGURES)
    expected = {
        "fig1_iterations.png": ("Fig. 1", ("4.0943",)),
        "fig2_engagements.png": ("Fig. 2", ("0.002",)),
        "fig3_engagements.png": ("Fig. 3", ("2.031", "0.001")),
    }
    for name, (number, noise) in expected.items():
        info = infos[name]
        assert info.title.startswith(number), info.title
        assert all(n in info.title for n in noise), info.title
        for ax in info.axes:
            assert ax.xlabel and ax.ylabel and ax.title, (name, ax)
            assert "[" in ax.xlabel and "[mm]" in ax.ylabel, (name, ax)
    fig1 = infos["fig1_iterations.png"]
    assert [a.title for a in fig1.axes] == [
        "firmware trust region (17)-(20) + probe",
        "Algorithm 1 as written (17)-(20)",
        "Levenberg-Marquardt baseline",
    ]
    assert all("iteration" in a.xlabel for a in fig1.axes)
    starts = {f"start {s:g} mm" for s in CONFIG.starts_mm}
    assert any("truth" in label for label in fig1.legend)
    assert all(any(s in label for label in fig1.legend) for s in starts)
    for index, name in ((1, "fig2_engagements.png"), (2, "fig3_engagements.png")):
        axes = infos[name].axes
        assert "iteration" in axes[0].xlabel and "engagement" in axes[1].xlabel
        for ax in axes[:2]:
            text = " ".join(ax.legend)
            assert "trust region" in text and "Levenberg-Marquardt" in text and "truth" in text
            assert "Algorithm 1 as written" in text
        # (a), (b): the first sequence in which LM fails; (c) counts every failure per method.
        summary = result.sequences[index]
        failing = [
            r.sequence
            for r in summary.records
            if any(
                abs(e - k) > CONFIG.tolerance_mm
                for e, k in zip(r.lm_estimates_mm, r.kiss_true_mm, strict=True)
            )
        ]
        shown = min(failing) if failing else 0
        assert axes[0].title.startswith(f"(a) sequence {shown},")
        assert axes[1].title.startswith(f"(b) sequence {shown}")
        assert ("the first with an LM failure" in axes[1].title) == bool(failing)
        legend = " ".join(axes[2].legend)
        for method, stats in (
            ("firmware trust region", summary.tr),
            ("Algorithm 1 as written", summary.a1),
            ("Levenberg-Marquardt", summary.lm),
        ):
            assert f"{method}: {stats.failures} failures" in legend
        assert "|estimate - truth|" in axes[2].ylabel


def test_the_table_compares_every_statement_and_says_why(result):
    md = (result.out_dir / "results.md").read_text()
    assert "| item | paper | measured | verdict | why |" in md
    for n, paper in ((1, 6), (2, 6), (3, 8)):
        assert f"| Fig. {n}: iterations to converge, firmware TR" in md
        assert f"| Fig. {n}: iterations to converge, Algorithm 1 as written" in md
        assert f"| {paper} iterations from the worst-case initial value |" in md
        assert f"| Fig. {n}: TR vs LM, one engagement" in md
        for start in CONFIG.starts_mm:
            assert (
                f"| Fig. {n}: Algorithm 1 as written vs LM, one engagement, start {start:g} mm"
                in md
            )
        assert f"| Fig. {n}: firmware TR vs Algorithm 1 as written" in md
        assert f"| Fig. {n}: TR vs LM across {CONFIG.engagements} engagements" in md
        assert (
            f"| Fig. {n}: Algorithm 1 as written vs LM across {CONFIG.engagements} engagements"
            in md
        )
    for item in ("lock-up and engagement time", "engine stall", "kiss-point in the loop"):
        assert f"| Figs. 5-6: {item} |" in md
    for item, paper, _ in QUANTITY_ITEMS:
        assert f"| {item} | {paper} |" in md
    assert md.count("| not run |") == CLOSED_LOOP_ROWS and "skipped on request" in md
    iteration_rows = [r for r in result.table if "iterations to converge" in r.item]
    assert len(iteration_rows) == 6
    for row in result.table:
        if row in iteration_rows:
            assert ITERATION_VERDICT.match(row.verdict), row.verdict
            assert "agrees" not in row.verdict
        else:
            assert row.verdict in VERDICTS, row
    # One markdown row per table row, every cell filled in (the why may be empty only when
    # the closed loop did not run).
    rows = [line for line in md.splitlines() if line.startswith("| Fig")]
    assert len(rows) >= len(result.table)
    assert all(r.why for r in result.table if r.verdict != "not run")


def test_results_json_matches_an_independent_recomputation_of_fig3(result):
    """Regenerate the Fig. 3 batch from the seeding documented in hil/paper/batches.py."""
    data = json.loads((result.out_dir / "results.json").read_text())
    batch = data["batches"][2]
    setting = PAPER_NOISE_SETTINGS[2]
    assert batch["figure"]["setting"]["name"] == setting.name
    params, clutch = IdentParams(), ClutchMapParams()
    rng = np.random.default_rng([SEED, 1, 2])
    e_tr, e_lm, it_tr, it_lm = [], [], [], []
    by_start = {}
    for _ in range(CONFIG.trials):
        kiss = rng.uniform(3.7, 4.7)
        ramp_end = rng.uniform(5.8, 6.5)
        d = make_engagement_data(
            rng,
            kiss,
            CONFIG.samples,
            setting.torque_noise_var_nm2,
            setting.xcls_noise_var_mm2,
            x_end_mm=ramp_end,
        )
        for start in (params.lower_mm, params.upper_mm):
            tr = trust_region_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, start)
            lm = lm_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, start, clutch)
            e_tr.append(tr.estimate_mm - kiss)
            e_lm.append(lm.estimate_mm - kiss)
            it_tr.append(tr.iterations)
            it_lm.append(lm.iterations)
            by_start.setdefault(start, []).append(abs(lm.estimate_mm - kiss))
    e_tr, e_lm = np.abs(e_tr), np.abs(e_lm)
    tr_json, lm_json = batch["tr"], batch["lm"]
    assert tr_json["n"] == lm_json["n"] == 2 * CONFIG.trials
    assert tr_json["rmse_mm"] == pytest.approx(math.sqrt(np.mean(e_tr**2)), rel=1e-12)
    assert lm_json["rmse_mm"] == pytest.approx(math.sqrt(np.mean(e_lm**2)), rel=1e-12)
    assert tr_json["max_abs_error_mm"] == pytest.approx(float(np.max(e_tr)), rel=1e-12)
    assert tr_json["failures"] == int(np.sum(e_tr > 0.05))
    assert lm_json["failures"] == int(np.sum(e_lm > 0.05))
    assert tr_json["iterations_median"] == float(np.median(it_tr))
    assert tr_json["iterations_max"] == max(it_tr)
    assert lm_json["iterations_median"] == float(np.median(it_lm))
    assert lm_json["iterations_max"] == max(it_lm)
    for start, errors in by_start.items():
        assert batch["lm_by_start"][f"{start:g}"]["failures"] == int(
            np.sum(np.array(errors) > 0.05)
        )
    # The table quotes these numbers.
    row = next(r for r in data["table"] if r["item"].startswith("Fig. 3: TR vs LM, one"))
    assert f"RMSE {math.sqrt(np.mean(e_tr**2)):.4f} mm" in row["measured"]
    assert f"failures {int(np.sum(e_lm > 0.05))}/{2 * CONFIG.trials}" in row["measured"]


def _fig3_batch() -> list[tuple[float, object]]:
    """The Fig. 3 batch regenerated from the seeding documented in hil/paper/batches.py."""
    setting = PAPER_NOISE_SETTINGS[2]
    rng = np.random.default_rng([SEED, 1, 2])
    out = []
    for _ in range(CONFIG.trials):
        kiss = rng.uniform(3.7, 4.7)
        ramp_end = rng.uniform(5.8, 6.5)
        d = make_engagement_data(
            rng,
            kiss,
            CONFIG.samples,
            setting.torque_noise_var_nm2,
            setting.xcls_noise_var_mm2,
            x_end_mm=ramp_end,
        )
        out.append((kiss, d))
    return out


def _rmse(errors) -> float:
    return math.sqrt(float(np.mean(np.asarray(errors) ** 2)))


def test_the_algorithm1_rows_match_an_independent_recomputation_of_fig3(result):
    """Algorithm 1 as written rerun on the regenerated Fig. 3 batch: the JSON and the rows."""
    data = json.loads((result.out_dir / "results.json").read_text())
    batch = data["batches"][2]
    params = IdentParams()
    starts = (params.lower_mm, params.upper_mm)
    err = {m: {s: [] for s in starts} for m in ("a1", "tr", "lm")}
    its = {s: [] for s in starts}
    flat_fail, differ, choice_fail = 0, 0, [0] * len(RADIUS_CHOICES)
    for kiss, d in _fig3_batch():
        for start in starts:
            args = (d.x_mm, d.slip_rad_s, d.torque_hat_nm, start)
            a1 = algorithm1_kisspoint(*args)
            tr = trust_region_kisspoint(*args)
            lm = lm_kisspoint(*args)
            for key, res in (("a1", a1), ("tr", tr), ("lm", lm)):
                err[key][start].append(abs(res.estimate_mm - kiss))
            its[start].append(a1.iterations)
            fails = abs(a1.estimate_mm - kiss) > 0.05
            flat_fail += int(fails and a1.iterations == 0 and a1.estimate_mm == start)
            differ += int(abs(a1.estimate_mm - tr.estimate_mm) > 0.05)
            for i, (_, choice) in enumerate(RADIUS_CHOICES):
                alt = algorithm1_kisspoint(*args, params, None, choice)
                choice_fail[i] += int(abs(alt.estimate_mm - kiss) > 0.05)
    a1_all = np.array(err["a1"][starts[0]] + err["a1"][starts[1]])
    assert batch["a1"]["n"] == a1_all.size == 2 * CONFIG.trials
    assert batch["a1"]["rmse_mm"] == pytest.approx(_rmse(a1_all), rel=1e-12)
    assert batch["a1"]["failures"] == int(np.sum(a1_all > 0.05))
    assert batch["a1_failures_from_flat_start"] == flat_fail  # every A1 failure here is flat
    assert batch["tr_a1_differ"] == differ
    assert list(batch["a1_choice_failures"].values()) == choice_fail
    rows = {r["item"]: r for r in data["table"]}

    def row(prefix: str) -> dict:
        return next(r for item, r in rows.items() if item.startswith(prefix))

    for start in starts:
        key = f"{start:g}"
        e_a1, e_lm = np.array(err["a1"][start]), np.array(err["lm"][start])
        f_a1, f_lm = int(np.sum(e_a1 > 0.05)), int(np.sum(e_lm > 0.05))
        stats = batch["a1_by_start"][key]
        assert stats["failures"] == f_a1
        assert stats["iterations_median"] == float(np.median(its[start]))
        assert stats["iterations_max"] == max(its[start])
        r = row(f"Fig. 3: Algorithm 1 as written vs LM, one engagement, start {key} mm")
        assert f"A1 RMSE {_rmse(e_a1):.4f} mm, failures {f_a1}/{CONFIG.trials}" in r["measured"]
        assert f"LM RMSE {_rmse(e_lm):.4f} mm, failures {f_lm}/{CONFIG.trials}" in r["measured"]
        # The paper's claim tested on Algorithm 1 as written: a tie is a "differs".
        if f_a1 == f_lm and abs(_rmse(e_a1) - _rmse(e_lm)) <= 1e-3:
            assert r["verdict"] == "differs" and r["why"].startswith("a tie")
        elif f_a1 < f_lm:
            assert r["verdict"] == "agrees"
    assert batch["a1_by_start"]["6"]["failures"] > 0  # this batch has a flat start
    # The iteration row quotes the range of the runs that reach the kiss-point.
    ok = [n for s in starts for n, e in zip(its[s], err["a1"][s], strict=True) if e <= 0.05]
    verdict = row("Fig. 3: iterations to converge, Algorithm 1")["verdict"]
    assert verdict.startswith(f"fewer than the paper ({min(ok)}-{max(ok)} vs 8)")
    assert f"; {int(np.sum(a1_all > 0.05))}/{a1_all.size} runs fail" in verdict
    additions = row("Fig. 3: firmware TR vs Algorithm 1")
    assert f"in {differ}/{2 * CONFIG.trials} runs" in additions["measured"]


def test_the_streaming_sequence_warm_starts_from_the_previous_engagement(result):
    summary = result.sequences[1]
    assert len(summary.records) == 2 * CONFIG.sequences
    for rec in summary.records:
        assert len(rec.tr_estimates_mm) == len(rec.kiss_true_mm) == CONFIG.engagements
        assert len(set(rec.kiss_true_mm)) == 1  # no drift by default
    # LM's run on engagement e starts from its estimate after e - 1: rerunning the second
    # engagement from the first estimate gives the recorded second estimate.
    rec = summary.records[0]
    rng = np.random.default_rng([SEED, 2, 1, 0])
    kiss0 = rng.uniform(3.7, 4.7)
    assert rec.kiss_true_mm[0] == kiss0
    setting = PAPER_NOISE_SETTINGS[1]
    datas = []
    for _ in range(2):
        ramp_end = rng.uniform(5.8, 6.5)
        datas.append(
            make_engagement_data(
                rng,
                kiss0,
                CONFIG.samples,
                setting.torque_noise_var_nm2,
                setting.xcls_noise_var_mm2,
                x_end_mm=ramp_end,
            )
        )
    lm1 = lm_kisspoint(datas[0].x_mm, datas[0].slip_rad_s, datas[0].torque_hat_nm, rec.start_mm)
    lm2 = lm_kisspoint(datas[1].x_mm, datas[1].slip_rad_s, datas[1].torque_hat_nm, lm1.estimate_mm)
    assert rec.lm_estimates_mm[:2] == (lm1.estimate_mm, lm2.estimate_mm)
    a1 = algorithm1_kisspoint(
        datas[0].x_mm, datas[0].slip_rad_s, datas[0].torque_hat_nm, rec.start_mm
    )
    a2 = algorithm1_kisspoint(
        datas[1].x_mm, datas[1].slip_rad_s, datas[1].torque_hat_nm, a1.estimate_mm
    )
    assert rec.a1_estimates_mm[:2] == (a1.estimate_mm, a2.estimate_mm)
    assert rec.a1_iterations[:2] == (a1.iterations, a2.iterations)


def test_lm_iterates_start_at_the_start_and_end_at_the_baselines_estimate():
    d = make_engagement_data(np.random.default_rng(3), 4.2, 150, 4.0943, 0.0, x_end_mm=6.3)
    for start in (3.0, 6.0):
        trace = lm_iterates_mm(d, start, CONFIG)
        lm = lm_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, start)
        assert trace[0] == start and trace[-1] == pytest.approx(lm.estimate_mm, abs=1e-12)
        assert len(trace) >= 2 and abs(trace[-1] - 4.2) < 0.05


def test_verdict_rules():
    def stats(failures, rmse, its=(3, 4)):
        return MethodStats(100, rmse, 2 * rmse, failures, float(np.median(its)), max(its))

    assert comparison_verdict(stats(0, 0.004), stats(17, 0.7), 1e-3)[0] == "agrees"
    assert comparison_verdict(stats(0, 0.004), stats(0, 0.0045), 1e-3)[0] == "differs"
    assert "tie" in comparison_verdict(stats(0, 0.004), stats(0, 0.0045), 1e-3)[1]
    assert comparison_verdict(stats(0, 0.004), stats(0, 0.02), 1e-3)[0] == "agrees"
    assert comparison_verdict(stats(3, 0.1), stats(1, 0.01), 1e-3)[0] == "differs"

    def its(failures, success):
        return MethodStats(100, 0.01, 0.02, failures, 3.0, 9, 0, success)

    assert iterations_verdict(6, its(0, (3, 3.0, 4)), True) == "fewer than the paper (3-4 vs 6)"
    assert iterations_verdict(6, its(0, (2, 4.0, 6)), True) == "as many as the paper (2-6 vs 6)"
    assert iterations_verdict(6, its(0, (5, 6.0, 7)), True) == "more than the paper (5-7 vs 6)"
    assert (
        iterations_verdict(8, its(17, (2, 3.0, 5)), True)
        == "fewer than the paper (2-5 vs 8); 17/100 runs fail"
    )
    assert iterations_verdict(8, its(0, (3, 3.0, 4)), False).endswith("not converged in every run")
    assert iterations_verdict(6, its(100, None), True).startswith("never reaches the kiss-point")


def test_closed_loop_is_skipped_with_a_reason_when_the_tcu_firmware_is_missing(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(launch, "TCU_APP_MODULE", "firmware_sim.tcu.no_such_app")
    config = ReproduceConfig(trials=1, sequences=1, engagements=1, figure_engagements=1)
    closed = launch.run_launch_figs_5_6(tmp_path, config)
    assert closed.status == "skipped"
    assert "firmware_sim/tcu/no_such_app.py" in closed.message
    assert not (tmp_path / "closed_loop").exists()
    rows = build_table([], [], closed, config)
    assert len(rows) == CLOSED_LOOP_ROWS and all(r.verdict == "not run" for r in rows)
    assert all("not present" in r.measured for r in rows)


def test_config_validation():
    with pytest.raises(ValueError, match="trials"):
        ReproduceConfig(trials=0)
    with pytest.raises(ValueError, match="bounds"):
        ReproduceConfig(kiss_range_mm=(2.5, 4.0))
    with pytest.raises(ValueError, match="bounds"):
        ReproduceConfig(drift_mm_per_engagement=0.2, engagements=12)


def test_cli_reproduce_writes_the_folder(tmp_path, capsys):
    out = tmp_path / "repro"
    assert main(["reproduce", "--out", str(out), "--trials", "2", "--skip-closed-loop"]) == 0
    text = capsys.readouterr().out
    assert "closed loop: skipped" in text
    assert (out / "results.md").is_file() and (out / "fig1_iterations.png").is_file()
    assert json.loads((out / "results.json").read_text())["config"]["trials"] == 2
    assert main(["reproduce", "--out", str(out), "--trials", "0"]) == 2


def test_closed_loop_launch_gives_figs_5_6_and_the_metrics_rows(tmp_path):
    if importlib.util.find_spec(launch.TCU_APP_MODULE) is None:
        pytest.skip(f"{launch.TCU_APP_MODULE} is not present yet: the closed loop cannot run")
    config = ReproduceConfig(trials=1, sequences=1, engagements=1, figure_engagements=1)
    closed = launch.run_launch_figs_5_6(tmp_path, config)
    assert closed.status == "ok", closed.message
    assert closed.figures == ("fig5_torques.png", "fig6_speeds.png")
    for name in closed.figures:
        assert matplotlib.image.imread(tmp_path / name).ndim == 3
    metrics = json.loads((tmp_path / "closed_loop" / "metrics.json").read_text())
    assert metrics["engagement_time_s"] == closed.metrics["engagement_time_s"]
    assert all(n > 0 for n in closed.signal_samples.values()), closed.signal_samples
    rows = build_table([], [], closed, config)
    assert [r.item for r in rows] == [
        "Figs. 5-6: lock-up and engagement time",
        "Figs. 5-6: engine stall",
        "Figs. 5-6: kiss-point in the loop",
        "Figs. 5-6: plotted signals",
    ] + [item for item, _, _ in QUANTITY_ITEMS]
    assert all(r.verdict in VERDICTS and r.why for r in rows)
    err = metrics["kisspoint_error_mm"]
    assert f"error {err:+.3f} mm" in rows[2].measured
    assert rows[1].verdict == ("agrees" if not metrics["stalled"] else "differs")
    _check_figs_5_6_rows(tmp_path / "closed_loop" / "bus.log", closed, metrics, rows)


def _check_figs_5_6_rows(log, closed, metrics, rows) -> None:
    """The quantities of Figs. 5-6 recomputed from the decoded log, one array per signal."""
    trace = load_trace(log, Protocol())

    def sig(message, signal):
        values = trace.get(message, signal)[1]
        assert len(values) == closed.steps, (message, signal)  # one frame per step
        return values

    by_item = {r.item: r for r in rows}
    q = closed.quantities
    torque = sig("ECU_EngineStatus", "EngineTorqueActual")
    assert (q.engine_torque_min_nm, q.engine_torque_max_nm) == (torque.min(), torque.max())
    cell = f"EngineTorqueActual {torque.min():.1f} .. {torque.max():.1f} Nm"
    assert by_item["Fig. 5: engine torque T_eng"].measured == cell
    request, mode = (
        sig("TCU_EngineTorqueReq", "TorqueRequest"),
        sig("TCU_EngineTorqueReq", "RequestMode"),
    )
    both = (mode[1:] != 0) & (mode[:-1] != 0)
    steps = np.abs(np.diff(request))[both]
    over = int(np.sum(steps > 20.0 + 1e-6))
    row = by_item["Fig. 5: engine torque change per step"]
    assert (
        f"max change {steps.max():.1f} Nm per step, {over} of {steps.size} changes" in row.measured
    )
    assert row.verdict == ("agrees" if over == 0 else "differs")
    state = sig("HIL_Truth", "ClutchState")
    launch_at = int(np.argmax(sig("DRIVER_Input", "LaunchRequest") > 0.5))
    slip = (state == 1) & (np.arange(state.size) >= launch_at)
    e = sig("TCU_ControlStatus", "ClutchTorqueEstimate") - sig("HIL_Truth", "TrueClutchTorque")
    rms, peak = math.sqrt(float(np.mean(e[slip] ** 2))), float(np.max(np.abs(e[slip])))
    row = by_item["Fig. 5: clutch-torque estimate T_fc^b"]
    assert (
        f"over {int(slip.sum())} slip samples: RMS {rms:.2f} Nm, max {peak:.2f} Nm" in row.measured
    )
    assert row.verdict == "not stated"
    assert q.engagement_time_s == pytest.approx(metrics["engagement_time_s"], abs=1e-9)
    speed = sig("ECU_EngineStatus", "EngineSpeed")
    assert by_item["Fig. 6: engine speed w_e"].verdict == (
        "agrees" if 60.0 <= speed.min() and speed.max() <= 600.0 else "differs"
    )
    setpoint = sig("TCU_ControlStatus", "ClutchTorqueSetpoint")
    assert (q.setpoint_min_nm, q.setpoint_max_nm) == (setpoint.min(), setpoint.max())


def test_a_rerun_without_the_closed_loop_removes_the_old_closed_loop_outputs(tmp_path):
    out = tmp_path / "out"
    (out / "closed_loop").mkdir(parents=True)
    (out / "closed_loop" / "bus.log").write_text("")
    (out / "fig5_torques.png").write_bytes(b"old")
    config = ReproduceConfig(
        trials=1, sequences=1, engagements=1, figure_engagements=1, skip_closed_loop=True
    )
    result = reproduce(out, config=config)
    assert not (out / "closed_loop").exists() and not (out / "fig5_torques.png").exists()
    assert "closed_loop/" not in result.files
