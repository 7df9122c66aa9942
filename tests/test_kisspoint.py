"""Kiss-point identification (17)-(20): interior trust region, LM baseline, streaming identifier.

The seeded batch: for each of the paper's three noise settings (torque-estimate variance
4.0943 N^2m^2; x_cls variance 0.002 mm^2; both at 2.031 and 0.001), 50 launches with the true
kiss-point drawn in [3.7, 4.7] mm and the end of the slip-phase ramp in [5.8, 6.5] mm (so some
launches never pass the upper bound 6.0 mm, where a start at that bound sees a zero gradient).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from firmware_sim.tcu.clutch_map import ClutchMapParams, clutch_capacity_nm, clutch_torque_nm
from firmware_sim.tcu.kisspoint import (
    IdentParams,
    IdentStatus,
    IdentWindow,
    KissPointIdentifier,
    kisspoint_residuals_nm,
    residual_rms_and_std_mm,
    select_samples,
    trust_region_kisspoint,
)
from hil.paper.identdata import PAPER_NOISE_SETTINGS, make_engagement_data
from hil.paper.kisspoint_lm import lm_kisspoint

CLUTCH = ClutchMapParams()
PARAMS = IdentParams()
TOL_MM = 0.05
N_TRIALS = 50
N_SAMPLES = 150
WORST_STARTS = (PARAMS.lower_mm, PARAMS.upper_mm)


@dataclass(frozen=True)
class Trial:
    setting: str
    data: object


@pytest.fixture(scope="module")
def batch() -> list[Trial]:
    trials = []
    for index, setting in enumerate(PAPER_NOISE_SETTINGS):
        rng = np.random.default_rng(20240 + index)
        for _ in range(N_TRIALS):
            kiss = rng.uniform(3.7, 4.7)
            x_end = rng.uniform(5.8, 6.5)
            data = make_engagement_data(
                rng,
                kiss,
                N_SAMPLES,
                setting.torque_noise_var_nm2,
                setting.xcls_noise_var_mm2,
                x_end_mm=x_end,
            )
            trials.append(Trial(setting.name, data))
    return trials


def _objective(c, data):
    window = select_samples(data.x_mm, data.slip_rad_s, data.torque_hat_nm, PARAMS, CLUTCH)
    r, _ = kisspoint_residuals_nm(c, window, CLUTCH, CLUTCH.x_cls_mm)
    return 0.5 * float(r @ r)


def test_data_generator_reproduces_the_papers_noise(batch):
    rng = np.random.default_rng(1)
    for setting in PAPER_NOISE_SETTINGS:
        d = make_engagement_data(
            rng, 4.2, 20000, setting.torque_noise_var_nm2, setting.xcls_noise_var_mm2
        )
        var_t = np.var(d.torque_hat_nm - d.torque_true_nm)
        var_x = np.var(d.x_cls_mm)
        assert var_t == pytest.approx(setting.torque_noise_var_nm2, rel=0.05, abs=1e-12)
        assert var_x == pytest.approx(setting.xcls_noise_var_mm2, rel=0.05, abs=1e-12)
    assert len(batch) == 3 * N_TRIALS
    assert all(np.all(np.diff(t.data.x_mm) >= 0) for t in batch)
    # Same seed, same data.
    a = make_engagement_data(np.random.default_rng(5), 4.2, 50, 4.0943, 0.002)
    b = make_engagement_data(np.random.default_rng(5), 4.2, 50, 4.0943, 0.002)
    np.testing.assert_array_equal(a.torque_hat_nm, b.torque_hat_nm)


@pytest.mark.parametrize("start", WORST_STARTS, ids=["start_lower", "start_upper"])
def test_streaming_identifier_converges_per_slot_from_worst_case_start(batch, start):
    """Algorithm 1 slot by slot: <= 8 iterations per slot, within 0.05 mm at the end."""
    for setting in PAPER_NOISE_SETTINGS:
        errors, worst_iters, zero_grad_starts = [], 0, 0
        problems = []
        for trial in (t for t in batch if t.setting == setting.name):
            d = trial.data
            ident = KissPointIdentifier(PARAMS, CLUTCH, initial_mm=start)
            first_run = True
            for x, w, t in zip(d.x_mm, d.slip_rad_s, d.torque_hat_nm, strict=True):
                res = ident.add_sample(x, w, t)
                if res is None or not res.status.updates_estimate and res.iterations == 0:
                    continue
                if first_run and res.step_history_mm and res.ratio_history:
                    window = select_samples(
                        d.x_mm[: ident.window_size],
                        d.slip_rad_s[: ident.window_size],
                        d.torque_hat_nm[: ident.window_size],
                        PARAMS,
                        CLUTCH,
                    )
                    _, j0 = kisspoint_residuals_nm(start, window, CLUTCH, CLUTCH.x_cls_mm)
                    zero_grad_starts += int(np.all(j0 == 0.0))
                first_run = False
                worst_iters = max(worst_iters, res.iterations)
                if res.status is not IdentStatus.CONVERGED or res.iterations > 8:
                    problems.append((res.status.value, res.iterations, res.message))
                lo_ok = min(res.history_mm) >= PARAMS.lower_mm
                up_ok = max(res.history_mm) <= PARAMS.upper_mm
                if not (lo_ok and up_ok):
                    problems.append(("left bounds", res.history_mm))
            errors.append(ident.estimate_mm - d.kisspoint_mm)
        errors = np.abs(np.array(errors))
        report = (
            f"{setting.name}, start {start} mm: max error {errors.max():.4f} mm, rmse "
            f"{math.sqrt(np.mean(errors**2)):.4f} mm, worst iterations per slot {worst_iters}, "
            f"zero-gradient first slots {zero_grad_starts}/{N_TRIALS}, problems {problems[:3]}"
        )
        print(report)
        assert not problems, report
        assert worst_iters <= 8, report
        assert errors.max() <= TOL_MM, report
        if start == PARAMS.upper_mm:
            # The launch reaches 6 mm only late, so every first slot starts on a flat objective.
            assert zero_grad_starts == N_TRIALS, report


def test_trust_region_beats_or_matches_lm_on_the_same_batch(batch):
    """Full-launch windows, both worst-case starts: TR accuracy >= LM accuracy."""
    lines, fails_tr, fails_lm = [], 0, 0
    sq_tr, sq_lm = [], []
    for setting in PAPER_NOISE_SETTINGS:
        for start in WORST_STARTS:
            e_tr, e_lm, iters = [], [], []
            for trial in (t for t in batch if t.setting == setting.name):
                d = trial.data
                tr = trust_region_kisspoint(
                    d.x_mm, d.slip_rad_s, d.torque_hat_nm, start, PARAMS, CLUTCH
                )
                lm = lm_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, start, CLUTCH)
                assert tr.status is IdentStatus.CONVERGED, tr.message
                assert PARAMS.lower_mm <= min(tr.history_mm) <= max(tr.history_mm)
                assert max(tr.history_mm) <= PARAMS.upper_mm
                e_tr.append(tr.estimate_mm - d.kisspoint_mm)
                e_lm.append(lm.estimate_mm - d.kisspoint_mm)
                iters.append(tr.iterations)
            e_tr, e_lm = np.abs(e_tr), np.abs(e_lm)
            f_tr, f_lm = int(np.sum(e_tr > TOL_MM)), int(np.sum(e_lm > TOL_MM))
            fails_tr += f_tr
            fails_lm += f_lm
            sq_tr.append(e_tr**2)
            sq_lm.append(e_lm**2)
            lines.append(
                f"{setting.name:12s} start {start}: TR rmse {math.sqrt(np.mean(e_tr**2)):.4f} mm "
                f"fails {f_tr}/{N_TRIALS} iters median {np.median(iters):.0f} max {max(iters)}"
                f" | LM rmse {math.sqrt(np.mean(e_lm**2)):.4f} mm fails {f_lm}/{N_TRIALS}"
            )
            assert f_tr == 0 and max(iters) <= 8, "\n".join(lines)
    rmse_tr = math.sqrt(np.mean(np.concatenate(sq_tr)))
    rmse_lm = math.sqrt(np.mean(np.concatenate(sq_lm)))
    report = "\n".join(
        lines
        + [
            f"overall: TR rmse {rmse_tr:.4f} fails {fails_tr}, "
            f"LM rmse {rmse_lm:.4f} fails {fails_lm}"
        ]
    )
    print(report)
    assert fails_tr <= fails_lm, report
    # Same objective: where both converge they agree to the stopping tolerance.
    assert rmse_tr <= rmse_lm + PARAMS.step_tol_mm, report


def test_zero_gradient_start_at_the_upper_bound_is_left_by_a_probe():
    d = make_engagement_data(np.random.default_rng(11), 4.2, N_SAMPLES, 4.0943, 0.0, x_end_mm=5.9)
    window = select_samples(d.x_mm, d.slip_rad_s, d.torque_hat_nm, PARAMS, CLUTCH)
    r0, j0 = kisspoint_residuals_nm(PARAMS.upper_mm, window, CLUTCH, CLUTCH.x_cls_mm)
    assert np.all(j0 == 0.0) and float(r0 @ j0) == 0.0  # flat: g = H = 0 at the start
    res = trust_region_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, PARAMS.upper_mm)
    assert res.status is IdentStatus.CONVERGED, res.message
    assert res.iterations <= 8
    assert abs(res.estimate_mm - 4.2) < TOL_MM, res
    assert res.step_history_mm[0] == pytest.approx(-PARAMS.initial_radius_mm)  # probe
    # LM has nothing to work with there and stays at its start.
    lm = lm_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, PARAMS.upper_mm, CLUTCH)
    print(
        f"zero-gradient start: TR {res.estimate_mm:.4f} mm in {res.iterations} iterations, "
        f"LM {lm.estimate_mm:.4f} mm ({lm.message})"
    )


def test_acceptance_rule_and_radius_update_of_step_8_3():
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(20):
        d = make_engagement_data(rng, rng.uniform(3.5, 5.0), 120, 4.0943, 0.002)
        for start in (3.0, 6.0, 4.0):
            res = trust_region_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, start)
            f = [_objective(c, d) for c in res.history_mm]
            assert all(b <= a for a, b in itertools.pairwise(f)), (
                "(20): the objective never increases"
            )
            radii = res.radius_history_mm
            for k in range(len(radii) - 1):
                s, ratio, r_k, r_next = (
                    abs(res.step_history_mm[k]),
                    res.ratio_history[k],
                    radii[k],
                    radii[k + 1],
                )
                assert s <= r_k * (1 + 1e-12), "step inside the trust region"
                if ratio < 0.25:
                    assert 0.25 * s - 1e-15 <= r_next <= 0.5 * r_k + 1e-15
                else:
                    assert r_k - 1e-15 <= r_next <= 2 * r_k + 1e-15
                # A step is taken exactly when it lowered the objective (20).
                moved = res.history_mm[k + 1] != res.history_mm[k]
                assert moved == (f[k + 1] < f[k])
                checked += 1
    assert checked > 20


def test_iterates_stay_inside_bounds_when_the_truth_lies_outside():
    rng = np.random.default_rng(13)
    for true_kiss, expected in ((2.6, PARAMS.lower_mm), (6.15, PARAMS.upper_mm)):
        d = make_engagement_data(rng, true_kiss, N_SAMPLES, 4.0943, 0.0, x_end_mm=6.75)
        for start in WORST_STARTS + (4.5,):
            res = trust_region_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, start)
            hist = np.array(res.history_mm)
            assert np.all((hist >= PARAMS.lower_mm) & (hist <= PARAMS.upper_mm)), hist
            assert res.status is IdentStatus.CONVERGED, res.message
            assert res.estimate_mm == pytest.approx(expected), res
            assert res.at_bound


def test_samples_near_and_beyond_xcls_are_left_out_and_do_not_bias():
    rng = np.random.default_rng(14)
    errs = []
    for _ in range(20):
        d = make_engagement_data(rng, 4.2, N_SAMPLES, 2.031, 0.002, x_end_mm=7.3)
        window = select_samples(d.x_mm, d.slip_rad_s, d.torque_hat_nm, PARAMS, CLUTCH)
        assert window.x_mm.max() <= CLUTCH.x_cls_mm - PARAMS.xcls_margin_mm
        assert window.n < N_SAMPLES
        res = trust_region_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, 6.0)
        assert res.status is IdentStatus.CONVERGED and res.iterations <= 8, res.message
        errs.append(res.estimate_mm - 4.2)
    assert np.max(np.abs(errs)) < TOL_MM, errs


def test_negative_slip_samples_are_left_out_and_do_not_bias():
    # (16a) is a torque magnitude, (16b) is signed: samples of a negative slip (engine slower
    # than the clutch: a rolling re-launch, engine braking) carry a negative torque estimate
    # that no kiss-point can fit. Only slip >= min_slip_rad_s (the launch direction) is used.
    rng = np.random.default_rng(16)
    d = make_engagement_data(rng, 4.2, N_SAMPLES, 2.031, 0.001)
    n_neg = 40
    x_neg = np.linspace(4.5, 6.5, n_neg)
    slip_neg = np.linspace(-60.0, -PARAMS.min_slip_rad_s, n_neg)
    torque_neg = -clutch_torque_nm(x_neg, 4.2, slip_neg, CLUTCH)
    assert np.all(torque_neg < 0.0)
    x = np.concatenate([x_neg, d.x_mm])
    slip = np.concatenate([slip_neg, d.slip_rad_s])
    torque = np.concatenate([torque_neg, d.torque_hat_nm])

    window = select_samples(x, slip, torque, PARAMS, CLUTCH)
    clean = select_samples(d.x_mm, d.slip_rad_s, d.torque_hat_nm, PARAMS, CLUTCH)
    assert window.n == clean.n and np.all(window.slip_rad_s > 0.0)
    # Kept (as a |slip| test would), they would pull the fit away from the truth.
    biased = IdentWindow(
        np.concatenate([x_neg, clean.x_mm]),
        np.concatenate([slip_neg, clean.slip_rad_s]),
        np.concatenate([torque_neg, clean.torque_hat_nm]),
        clutch_capacity_nm(np.concatenate([slip_neg, clean.slip_rad_s]), CLUTCH),
    )
    grid = np.linspace(PARAMS.lower_mm, PARAMS.upper_mm, 301)
    cost = [float(np.sum(kisspoint_residuals_nm(c, biased, CLUTCH, 7.0)[0] ** 2)) for c in grid]
    assert abs(grid[int(np.argmin(cost))] - 4.2) > 5 * TOL_MM
    for start in WORST_STARTS:
        with_neg = trust_region_kisspoint(x, slip, torque, start)
        without = trust_region_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, start)
        assert with_neg.status is IdentStatus.CONVERGED, with_neg.message
        assert with_neg.estimate_mm == without.estimate_mm
        assert with_neg.n_samples == without.n_samples
        assert abs(with_neg.estimate_mm - 4.2) < TOL_MM
        lm_with = lm_kisspoint(x, slip, torque, start)
        lm_without = lm_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, start)
        assert lm_with.estimate_mm == lm_without.estimate_mm

    # The streaming identifier does not let them into its window either.
    ident = KissPointIdentifier(PARAMS, CLUTCH, initial_mm=4.0)
    for xi, si, ti in zip(x_neg, slip_neg, torque_neg, strict=True):
        assert ident.add_sample(xi, si, ti) is None
    assert ident.window_size == 0 and ident.rejected_samples == n_neg


def test_windows_without_excitation_keep_the_last_estimate_and_say_so():
    rng = np.random.default_rng(15)
    n = 100
    slip = np.full(n, 100.0)
    cases = {
        "clutch open": (np.linspace(2.0, 3.9, n), rng.normal(0.0, 2.0, n)),
        "position held": (np.full(n, 5.5), 40.0 + rng.normal(0.0, 2.0, n)),
        "noise only, large": (np.linspace(2.0, 3.9, n), rng.normal(0.0, 25.0, n)),
    }
    for name, (x, torque) in cases.items():
        res = trust_region_kisspoint(x, slip, torque, 4.7)
        assert res.status is IdentStatus.INSUFFICIENT_EXCITATION, (name, res.message)
        assert res.estimate_mm == 4.7, name
        assert res.message, name
    # Too few samples, and none at all.
    res = trust_region_kisspoint(np.full(5, 5.0), np.full(5, 50.0), np.full(5, 60.0), 4.7)
    assert res.status is IdentStatus.INSUFFICIENT_EXCITATION and res.estimate_mm == 4.7
    res = trust_region_kisspoint([], [], [], 4.7)
    assert res.status is IdentStatus.NO_DATA and res.estimate_mm == 4.7

    ident = KissPointIdentifier(PARAMS, CLUTCH, initial_mm=4.7)
    results = []
    for x, t in zip(*cases["clutch open"], strict=True):
        res = ident.add_sample(x, 100.0, t)
        if res is not None:
            results.append(res)
    assert len(results) == n // PARAMS.slot_samples
    assert all(r.status is IdentStatus.INSUFFICIENT_EXCITATION for r in results)
    assert ident.estimate_mm == 4.7


def test_identifier_rejects_bad_and_locked_samples():
    ident = KissPointIdentifier(PARAMS, CLUTCH, initial_mm=4.0)
    for bad in (
        (math.nan, 50.0, 10.0),
        (5.0, math.inf, 10.0),
        (5.0, 50.0, -math.inf),
        (5.0, 0.5, 10.0),
        ("x", 50.0, 10.0),
    ):
        assert ident.add_sample(*bad) is None
    assert ident.rejected_samples == 5
    assert ident.window_size == 0
    res = trust_region_kisspoint([5.0, math.nan], [50.0, 50.0], [10.0, 10.0], 4.0)
    assert res.n_samples == 1


def test_identifier_tracks_a_drifting_kisspoint_across_engagements():
    """A new engagement starts a new window, warm-started from the last estimate."""
    rng = np.random.default_rng(16)
    ident = KissPointIdentifier(PARAMS, CLUTCH, initial_mm=PARAMS.upper_mm)
    for true_kiss in (4.2, 4.2, 4.45, 4.45, 3.9):
        d = make_engagement_data(rng, true_kiss, N_SAMPLES, 2.031, 0.001)
        ident.reset_window()
        assert ident.window_size == 0
        runs = []
        for x, w, t in zip(d.x_mm, d.slip_rad_s, d.torque_hat_nm, strict=True):
            res = ident.add_sample(x, w, t)
            if res is not None:
                runs.append(res)
                assert res.iterations <= 8
        converged = [r for r in runs if r.status is IdentStatus.CONVERGED]
        assert converged, [r.message for r in runs]
        # Warm start: each run starts where the previous accepted one ended.
        assert converged[0].start_mm == pytest.approx(runs[0].start_mm)
        assert abs(ident.estimate_mm - true_kiss) < TOL_MM, (true_kiss, ident.estimate_mm)
    assert ident.window_size == PARAMS.window_samples


def test_lm_reports_its_evaluations_honestly():
    d = make_engagement_data(np.random.default_rng(17), 4.2, N_SAMPLES, 4.0943, 0.0)
    lm = lm_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, 3.0, CLUTCH)
    assert lm.iterations == lm.n_jacobian_evals >= 1
    assert lm.n_function_evals >= lm.n_jacobian_evals
    assert abs(lm.estimate_mm - 4.2) < TOL_MM
    tr = trust_region_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, 3.0)
    assert tr.n_samples == lm.n_samples
    assert tr.estimate_mm == pytest.approx(lm.estimate_mm, abs=2 * PARAMS.step_tol_mm)


def test_both_methods_report_the_fit_quality_of_one_function():
    d = make_engagement_data(np.random.default_rng(18), 4.2, N_SAMPLES, 4.0943, 0.0)
    window = select_samples(d.x_mm, d.slip_rad_s, d.torque_hat_nm, PARAMS, CLUTCH)
    for res in (
        lm_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, 3.0, CLUTCH),
        trust_region_kisspoint(d.x_mm, d.slip_rad_s, d.torque_hat_nm, 3.0),
    ):
        r, j = kisspoint_residuals_nm(res.estimate_mm, window, CLUTCH, CLUTCH.x_cls_mm)
        rms, std = residual_rms_and_std_mm(r, j)
        assert (res.residual_rms_nm, res.estimate_std_mm) == (rms, std)
        sigma = math.sqrt(float(r @ r) / (r.size - 1))
        assert std == pytest.approx(sigma / math.sqrt(float(j @ j)), rel=1e-12)
        assert rms == pytest.approx(math.sqrt(float(np.mean(r**2))), rel=1e-12)


def test_parameter_validation():
    with pytest.raises(ValueError, match="lower_mm"):
        IdentParams(lower_mm=6.0, upper_mm=3.0)
    with pytest.raises(ValueError, match="slot_samples"):
        IdentParams(window_samples=10, slot_samples=20)
    with pytest.raises(ValueError, match="max_iterations"):
        IdentParams(max_iterations=0)
    with pytest.raises(ValueError, match="upper_mm"):
        trust_region_kisspoint([5.0], [50.0], [1.0], 4.0, IdentParams(upper_mm=7.5))
    with pytest.raises(ValueError, match="start_mm"):
        trust_region_kisspoint([5.0], [50.0], [1.0], math.nan)
    with pytest.raises(ValueError, match="same length"):
        trust_region_kisspoint([5.0, 5.1], [50.0], [1.0], 4.0)
