"""Clutch torque map (1)-(3)/(16a), its kiss-point derivative and its inverse."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.tcu.clutch_map import (
    ClutchMapParams,
    clutch_capacity_nm,
    clutch_torque_and_dkiss,
    clutch_torque_dkiss_nm_per_mm,
    clutch_torque_nm,
    cushion_force_n,
    throwout_for_torque_mm,
)

P = ClutchMapParams()
KISS = 4.2


def test_capacity_is_the_papers_425_nm_at_zero_slip_and_falls_with_slip():
    assert P.capacity_locked_nm == pytest.approx(2 * 0.11 * 0.40 * 4830.0)
    assert P.capacity_locked_nm == pytest.approx(425.04)
    # (3): mu - beta |w| = 0.40 - 2e-4 * 100 = 0.38, for either sign of the slip.
    assert clutch_capacity_nm(100.0, P) == pytest.approx(2 * 0.11 * 0.38 * 4830.0)
    assert clutch_capacity_nm(-100.0, P) == pytest.approx(2 * 0.11 * 0.38 * 4830.0)
    # sat(): never below mu_sat_min, even at an absurd slip.
    assert clutch_capacity_nm(5000.0, P) == pytest.approx(2 * 0.11 * 0.20 * 4830.0)
    assert clutch_capacity_nm(5000.0, ClutchMapParams(mu_sat_min=0.0)) == 0.0


def test_torque_against_hand_values_at_kisspoint_cls_and_between():
    # At and below the kiss-point the pads are apart.
    assert clutch_torque_nm(KISS, KISS, 0.0, P) == 0.0
    assert clutch_torque_nm(3.0, KISS, 50.0, P) == 0.0
    # At and above x_cls the cushion spring is flat: full capacity.
    assert clutch_torque_nm(7.0, KISS, 0.0, P) == pytest.approx(425.04)
    assert clutch_torque_nm(9.0, KISS, 0.0, P) == pytest.approx(425.04)
    # Half way: u = (5.6 - 4.2) / (7 - 4.2) = 0.5, F_fc = F (1 - sqrt(0.75)).
    shape = 1.0 - math.sqrt(0.75)
    assert clutch_torque_nm(5.6, KISS, 0.0, P) == pytest.approx(425.04 * shape)
    assert clutch_torque_nm(5.6, KISS, 100.0, P) == pytest.approx(2 * 0.11 * 0.38 * 4830 * shape)
    assert cushion_force_n(5.6, KISS, P) == pytest.approx(4830.0 * shape)
    # u = 0.8 at x = 4.2 + 0.8 * 2.8 = 6.44: F (1 - 0.6).
    assert clutch_torque_nm(6.44, KISS, 0.0, P) == pytest.approx(425.04 * 0.4)


def test_torque_is_vectorised_and_monotone_in_position():
    x = np.linspace(0.0, 10.0, 1001)
    t = clutch_torque_nm(x, KISS, 30.0, P)
    assert t.shape == x.shape
    assert np.all(np.diff(t) >= 0.0)
    assert t[0] == 0.0 and t[-1] == pytest.approx(float(clutch_capacity_nm(30.0, P)))


def test_per_sample_xcls_override_moves_the_saturation_point():
    t = clutch_torque_nm(np.array([6.9, 6.9]), KISS, 0.0, P, x_cls_mm=np.array([6.9, 7.1]))
    assert t[0] == pytest.approx(425.04)
    assert t[1] < 425.04


def test_kisspoint_derivative_matches_central_differences():
    x = np.linspace(3.5, 7.5, 161)
    slip = np.linspace(0.0, 150.0, x.size)
    for c in (3.2, 4.2, 5.5):
        h = 1e-6
        fd = (clutch_torque_nm(x, c + h, slip, P) - clutch_torque_nm(x, c - h, slip, P)) / (2 * h)
        an = clutch_torque_dkiss_nm_per_mm(x, c, slip, P)
        # Central differences are poor right at the kinks x = c and x = x_cls; skip those.
        smooth = (np.abs(x - c) > 1e-3) & (np.abs(x - P.x_cls_mm) > 1e-3)
        np.testing.assert_allclose(an[smooth], fd[smooth], rtol=1e-5, atol=1e-4)
        t2, d2 = clutch_torque_and_dkiss(x, c, slip, P)
        np.testing.assert_array_equal(d2, an)
        np.testing.assert_array_equal(t2, clutch_torque_nm(x, c, slip, P))


def test_kisspoint_derivative_stays_bounded_at_xcls_where_the_position_slope_does_not():
    c = KISS
    cap = P.capacity_locked_nm
    x = P.x_cls_mm - np.logspace(-2, -12, 11)
    d = clutch_torque_dkiss_nm_per_mm(x, c, 0.0, P)
    assert np.all(np.isfinite(d))
    # Closed form of the bound: u sqrt((1-u)/(1+u)) peaks where 1 - u^2 = u, i.e. at
    # u = (sqrt(5) - 1) / 2, with the value u^(5/2) (~0.300).
    bound = cap / (P.x_cls_mm - c) * ((math.sqrt(5.0) - 1.0) / 2.0) ** 2.5
    u = np.linspace(0, 1, 100001)
    grid = np.abs(clutch_torque_dkiss_nm_per_mm(c + u * (P.x_cls_mm - c), c, 0.0, P))
    assert np.max(grid) == pytest.approx(bound, rel=1e-6)
    assert np.max(np.abs(d)) <= bound
    assert abs(d[-1]) < 1e-3  # -> 0 at x_cls
    # ... whereas the slope in x grows without bound (finite differences in x).
    eps = 1e-9
    slope = (clutch_torque_nm(x[-1], c, 0.0, P) - clutch_torque_nm(x[-1] - eps, c, 0.0, P)) / eps
    assert slope > 100 * bound


def test_zero_derivative_outside_the_contact_range():
    assert clutch_torque_dkiss_nm_per_mm(4.0, 4.2, 0.0, P) == 0.0
    assert clutch_torque_dkiss_nm_per_mm(7.5, 4.2, 0.0, P) == 0.0


@pytest.mark.parametrize("slip", [0.0, 80.0, 150.0])
def test_inverse_round_trip(slip):
    cap = float(clutch_capacity_nm(slip, P))
    torque = np.linspace(0.5, cap - 0.5, 400)
    x = throwout_for_torque_mm(torque, KISS, slip, P)
    np.testing.assert_allclose(clutch_torque_nm(x, KISS, slip, P), torque, rtol=1e-9, atol=1e-9)
    assert np.all((x > KISS) & (x < P.x_cls_mm))


def test_inverse_is_monotone_bounded_and_defined_outside_the_range():
    torque = np.linspace(-100.0, 600.0, 7001)
    for c in (0.1, 3.0, KISS, 6.5):
        x = throwout_for_torque_mm(torque, c, 20.0, P, standby_gap_mm=0.3)
        assert np.all(np.diff(x) >= 0.0), f"not monotone for kiss-point {c}"
        assert np.all((x >= 0.0) & (x <= P.stroke_max_mm))
        # T <= 0: standby just short of contact (clipped at the stroke start).
        assert np.all(x[torque <= 0.0] == pytest.approx(max(c - 0.3, 0.0)))
        # T >= capacity: x_cls.
        cap = float(clutch_capacity_nm(20.0, P))
        assert np.all(x[torque >= cap] == pytest.approx(P.x_cls_mm))
    # Scalar use, vectorised slip, and zero capacity (absurd slip) -> x_cls for T > 0.
    assert float(throwout_for_torque_mm(0.0, KISS, 0.0, P, standby_gap_mm=0.5)) == 3.7
    assert throwout_for_torque_mm(50.0, KISS, np.array([0.0, 150.0]), P).shape == (2,)
    no_friction = ClutchMapParams(mu_sat_min=0.0)
    assert float(throwout_for_torque_mm(10.0, KISS, 5000.0, no_friction)) == P.x_cls_mm


def test_bad_inputs_raise_value_errors_naming_the_parameter():
    with pytest.raises(ValueError, match="kisspoint_mm"):
        clutch_torque_nm(5.0, 7.0, 0.0, P)
    with pytest.raises(ValueError, match="kisspoint_mm"):
        clutch_torque_nm(5.0, -0.1, 0.0, P)
    with pytest.raises(ValueError, match="x_mm"):
        clutch_torque_nm(np.array([5.0, np.nan]), KISS, 0.0, P)
    with pytest.raises(ValueError, match="torque_nm"):
        throwout_for_torque_mm(np.inf, KISS, 0.0, P)
    with pytest.raises(ValueError, match="standby_gap_mm"):
        throwout_for_torque_mm(1.0, KISS, 0.0, P, standby_gap_mm=-1.0)
    with pytest.raises(ValueError, match="x_cls_mm"):
        ClutchMapParams(x_cls_mm=11.0)
    with pytest.raises(ValueError, match="mu"):
        ClutchMapParams(mu=0.0)
    with pytest.raises(ValueError, match="mu_sat_min"):
        ClutchMapParams(mu_sat_min=0.5)


def test_the_scalar_forms_equal_the_vectorised_ones_bit_for_bit() -> None:
    from firmware_sim.tcu.clutch_map import (
        clutch_torque_nm,
        clutch_torque_scalar_nm,
        throwout_for_torque_mm,
        throwout_for_torque_scalar_mm,
    )

    p = ClutchMapParams()
    rng = np.random.default_rng(7)
    for _ in range(2000):
        kiss = float(rng.uniform(0.0, p.x_cls_mm * 0.99))
        x = float(rng.uniform(-1.0, p.x_cls_mm + 1.0))
        slip = float(rng.uniform(-400.0, 400.0))
        torque = float(rng.uniform(-50.0, 1.2 * p.capacity_locked_nm))
        assert clutch_torque_scalar_nm(x, kiss, slip, p) == float(
            clutch_torque_nm(x, kiss, slip, p)
        )
        assert throwout_for_torque_scalar_mm(torque, kiss, slip, p, 0.3) == float(
            throwout_for_torque_mm(torque, kiss, slip, p, standby_gap_mm=0.3)
        )
    with pytest.raises(ValueError, match="kisspoint_mm"):
        clutch_torque_scalar_nm(1.0, p.x_cls_mm, 0.0, p)
    with pytest.raises(ValueError, match="torque_nm"):
        throwout_for_torque_scalar_mm(math.nan, 1.0, 0.0, p)
