"""Algorithm 1 as written (hil/paper/algorithm1.py) against closed forms and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.kisspoint import (
    IdentParams,
    IdentStatus,
    kisspoint_residuals_nm,
    select_samples,
    trust_region_kisspoint,
)
from hil.paper.algorithm1 import (
    RADIUS_CHOICES,
    Algorithm1Params,
    algorithm1_kisspoint,
    kisspoint_second_derivative,
    new_radius,
    solve_subproblem,
)
from hil.paper.identdata import make_engagement_data

PARAMS, CLUTCH = IdentParams(), ClutchMapParams()


def _objective(c: float, data) -> float:
    window = select_samples(data.x_mm, data.slip_rad_s, data.torque_hat_nm, PARAMS, CLUTCH)
    r, _ = kisspoint_residuals_nm(c, window, CLUTCH, PARAMS.x_cls(CLUTCH))
    return 0.5 * float(r @ r)


def _clean(kiss: float, x_end: float = 6.3):
    return make_engagement_data(np.random.default_rng(0), kiss, 150, 0.0, 0.0, x_end_mm=x_end)


def _run(data, start, params=None, ident=PARAMS):
    return algorithm1_kisspoint(
        data.x_mm, data.slip_rad_s, data.torque_hat_nm, start, ident, CLUTCH, params
    )


def test_the_subproblem_solution_is_the_brute_force_minimum_of_19():
    rng = np.random.default_rng(1)
    cases = [(g, h, r) for g, h, r in rng.normal(0, 3, (300, 3))]
    cases += [(0.0, 0.0, 1.0), (0.0, -2.0, 1.0), (0.0, 2.0, 0.5), (3.0, 0.0, 0.7)]
    for g, h, radius in cases:
        radius = abs(radius) + 1e-3
        s = solve_subproblem(g, h, radius)
        grid = np.linspace(-radius, radius, 20001)
        psi = g * grid + 0.5 * h * grid**2
        assert abs(s) <= radius
        assert g * s + 0.5 * h * s * s <= float(np.min(psi)) + 1e-12, (g, h, radius, s)
    assert solve_subproblem(0.0, 0.0, 1.0) == 0.0  # flat model: the minimum-norm solution


def test_the_second_derivative_matches_finite_differences_of_the_jacobian():
    data = make_engagement_data(np.random.default_rng(2), 4.2, 150, 4.0943, 0.0)
    window = select_samples(data.x_mm, data.slip_rad_s, data.torque_hat_nm, PARAMS, CLUTCH)
    x_cls = PARAMS.x_cls(CLUTCH)
    for c in (3.2, 4.0, 4.5, 5.5):
        h = 1e-6
        _, j_up = kisspoint_residuals_nm(c + h, window, CLUTCH, x_cls)
        _, j_dn = kisspoint_residuals_nm(c - h, window, CLUTCH, x_cls)
        fd = (j_up - j_dn) / (2 * h)
        exact = kisspoint_second_derivative(c, window, x_cls)
        away = np.abs(window.x_mm - c) > 1e-3  # the kink of (16a) at x = c
        assert np.any(exact[away] != 0.0)
        np.testing.assert_allclose(exact[away], fd[away], rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("kiss", [3.7, 4.2, 4.7])
def test_clean_data_from_the_lower_bound_reach_the_closed_form_and_brute_force_minimum(kiss):
    data = _clean(kiss)
    res = _run(data, PARAMS.lower_mm)
    assert res.status is IdentStatus.CONVERGED
    # Noise-free: f(kiss) = 0. It stops when the step of (19) is below step_tol_mm, not taken.
    assert abs(res.estimate_mm - kiss) <= PARAMS.step_tol_mm
    tight = _run(data, PARAMS.lower_mm, ident=IdentParams(step_tol_mm=1e-9))
    assert tight.estimate_mm == pytest.approx(kiss, abs=1e-8)
    grid = np.linspace(PARAMS.lower_mm, PARAMS.upper_mm, 3001)  # 1 um apart
    best = grid[int(np.argmin([_objective(c, data) for c in grid]))]
    assert abs(tight.estimate_mm - best) <= 0.5e-3 + 1e-9
    assert _objective(tight.estimate_mm, data) <= _objective(best, data) + 1e-12


def test_from_the_upper_bound_it_reaches_the_minimum_when_the_ramp_passes_the_bound():
    data = _clean(4.2, x_end=6.3)  # samples beyond 6 mm: a nonzero gradient at l_up
    res = _run(data, PARAMS.upper_mm)
    assert res.status is IdentStatus.CONVERGED
    assert abs(res.estimate_mm - 4.2) <= PARAMS.step_tol_mm


def test_a_flat_start_is_stationary_and_kept_where_the_firmware_probes():
    data = _clean(4.2, x_end=5.9)  # no sample beyond 6 mm: f is flat at l_up
    res = _run(data, PARAMS.upper_mm)
    assert res.estimate_mm == PARAMS.upper_mm and res.iterations == 0
    assert res.status is IdentStatus.CONVERGED and "flat" in res.message
    tr = trust_region_kisspoint(data.x_mm, data.slip_rad_s, data.torque_hat_nm, PARAMS.upper_mm)
    assert tr.estimate_mm == pytest.approx(4.2, abs=1e-3)  # the firmware's probe gets there


def test_every_iteration_follows_update_rule_20_and_the_radius_rule():
    noisy = make_engagement_data(np.random.default_rng(5), 4.4, 150, 4.0943, 0.002)
    far = make_engagement_data(np.random.default_rng(0), 4.7, 150, 4.0943, 0.002)
    wide = IdentParams(initial_radius_mm=3.0)  # R_1 = 3 mm: a first step that overshoots
    cases = [(noisy, 4.4, s, PARAMS) for s in (PARAMS.lower_mm, PARAMS.upper_mm, 4.9)]
    cases += [(far, 4.7, s, wide) for s in (PARAMS.lower_mm, 3.5, PARAMS.upper_mm)]
    rejected_inside = 0
    for data, kiss, start, ident in cases:
        res = _run(data, start, ident=ident)
        assert len(res.history_mm) == res.iterations + 1 == len(res.step_history_mm) + 1
        assert res.radius_history_mm[0] == ident.initial_radius_mm
        for k, s in enumerate(res.step_history_mm):
            c, c_next, radius = res.history_mm[k], res.history_mm[k + 1], res.radius_history_mm[k]
            assert abs(s) <= radius + 1e-15
            trial = c + s
            inside = PARAMS.lower_mm <= trial <= PARAMS.upper_mm
            better = inside and _objective(trial, data) < _objective(c, data)
            assert c_next == (trial if better else c)
            rejected_inside += int(inside and not better)
            ratio = res.ratio_history[k]
            assert math.isnan(ratio) == (not inside)
            if k + 1 < len(res.radius_history_mm):
                r_next = res.radius_history_mm[k + 1]
                if not ratio >= 0.25:
                    assert 0.25 * abs(s) - 1e-15 <= r_next <= 0.5 * radius + 1e-15
                else:
                    assert radius <= r_next <= 2 * radius
        assert abs(res.estimate_mm - kiss) < 0.05
    assert rejected_inside >= 2  # the rejection branch of (20) was exercised


def test_the_ratio_of_83_is_the_actual_over_the_predicted_reduction():
    data = make_engagement_data(np.random.default_rng(6), 4.0, 150, 2.031, 0.0)
    window = select_samples(data.x_mm, data.slip_rad_s, data.torque_hat_nm, PARAMS, CLUTCH)
    x_cls = PARAMS.x_cls(CLUTCH)
    res = _run(data, PARAMS.lower_mm)
    c, s = res.history_mm[0], res.step_history_mm[0]
    r, j = kisspoint_residuals_nm(c, window, CLUTCH, x_cls)
    g = float(r @ j)
    h = float(j @ j + r @ kisspoint_second_derivative(c, window, x_cls))
    predicted = -(g * s + 0.5 * h * s * s)
    actual = _objective(c, data) - _objective(c + s, data)
    assert res.ratio_history[0] == pytest.approx(actual / predicted, rel=1e-9)


def test_a_step_out_of_the_bounds_is_rejected_and_the_estimate_stays_inside():
    data = _clean(2.8)  # the minimiser lies below l_lo = 3 mm
    res = _run(data, PARAMS.lower_mm)
    assert all(PARAMS.lower_mm <= c <= PARAMS.upper_mm for c in res.history_mm)
    assert res.estimate_mm == PARAMS.lower_mm and res.status is IdentStatus.CONVERGED
    assert res.iterations >= 1 and all(math.isnan(r) for r in res.ratio_history)


def test_the_radius_choices_are_the_ends_of_the_papers_intervals():
    labels = [label for label, _ in RADIUS_CHOICES]
    assert len(set(labels)) == 4
    for _, p in RADIUS_CHOICES:
        shrink = new_radius(1.0, 0.6, 0.1, p)
        grow = new_radius(1.0, 1.0, 0.9, p)
        assert shrink == (0.15 if p.shrink_position == 0.0 else 0.5)
        assert grow == (1.0 if p.grow_position == 0.0 else 2.0)
    assert new_radius(1.0, 0.6, math.nan, Algorithm1Params()) == pytest.approx(0.15)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="shrink_position"):
        Algorithm1Params(shrink_position=1.5)
    with pytest.raises(ValueError, match="max_iterations"):
        Algorithm1Params(max_iterations=0)
    data = _clean(4.2)
    with pytest.raises(ValueError, match="start_mm"):
        _run(data, 6.5)
    res = algorithm1_kisspoint([], [], [], 4.0)
    assert res.status is IdentStatus.NO_DATA and res.estimate_mm == 4.0
