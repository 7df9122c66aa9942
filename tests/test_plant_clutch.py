"""Clutch characteristic (1)-(3) against hand computations."""

import math

import pytest

from hil.plant import (
    ClutchParams,
    cushion_force_n,
    friction_coefficient,
    lock_capacity_nm,
    slip_torque_nm,
)

P = ClutchParams()  # x_cnt 4.2 mm, x_cls 7.0 mm, F_max 4830 N, n 2, R 0.11 m, mu 0.40


def test_cushion_force_at_kiss_point_close_point_and_outside():
    f = P.cushion_force_max_n
    assert cushion_force_n(P.kiss_point_mm, P.kiss_point_mm, P.close_point_mm, f) == 0.0
    assert cushion_force_n(P.close_point_mm, P.kiss_point_mm, P.close_point_mm, f) == f
    assert cushion_force_n(0.0, P.kiss_point_mm, P.close_point_mm, f) == 0.0
    assert cushion_force_n(4.19, P.kiss_point_mm, P.close_point_mm, f) == 0.0
    assert cushion_force_n(9.5, P.kiss_point_mm, P.close_point_mm, f) == f


@pytest.mark.parametrize("u", [0.1, 0.25, 0.5, 0.8, 0.99])
def test_cushion_force_between_matches_eq_2(u):
    x = 4.2 + u * (7.0 - 4.2)
    expected = 4830.0 * (1.0 - math.sqrt(1.0 - u * u))
    got = cushion_force_n(x, 4.2, 7.0, 4830.0)
    assert got == pytest.approx(expected, rel=1e-12), f"F_fc({x} mm)"


def test_cushion_force_midpoint_value_by_hand():
    # u = 1/2: F = F_max (1 - sqrt(3)/2) = 4830 * 0.1339746 = 647.10 N
    assert cushion_force_n(5.6, 4.2, 7.0, 4830.0) == pytest.approx(647.0973, abs=1e-3)


def test_cushion_force_monotone_and_continuous_at_the_ends():
    xs = [4.2 + 2.8 * k / 1000 for k in range(1001)]
    fs = [cushion_force_n(x, 4.2, 7.0, 4830.0) for x in xs]
    assert all(b >= a for a, b in zip(fs, fs[1:], strict=False))
    assert cushion_force_n(4.2 + 1e-9, 4.2, 7.0, 4830.0) < 1e-3
    assert cushion_force_n(7.0 - 1e-9, 4.2, 7.0, 4830.0) == pytest.approx(4830.0, rel=1e-4)


def test_capacity_of_closed_clutch_is_425_nm():
    assert P.capacity_max_nm == pytest.approx(2 * 0.11 * 0.40 * 4830.0)
    assert P.capacity_max_nm == pytest.approx(425.04, abs=1e-9)
    assert lock_capacity_nm(10.0, P.kiss_point_mm, P) == pytest.approx(425.04)
    assert lock_capacity_nm(P.kiss_point_mm, P.kiss_point_mm, P) == 0.0


def test_friction_falls_with_slip_and_saturates():
    assert friction_coefficient(0.0, P) == 0.40
    assert friction_coefficient(500.0, P) == pytest.approx(0.40 - 2e-4 * 500.0)
    assert friction_coefficient(-500.0, P) == friction_coefficient(500.0, P)
    # 0.40 - 2e-4 * 1500 = 0.10 < mu_sat_min = 0.20: the lower sat limit holds
    assert friction_coefficient(1500.0, P) == P.mu_sat_min
    # a negative beta is rejected, so the upper limit mu is never exceeded
    with pytest.raises(ValueError, match="beta_s_rad"):
        ClutchParams(beta_s_rad=-1e-4)


def test_slip_torque_opposes_slip_eq_1():
    x = 5.6  # F = 647.0973 N
    slip = 100.0
    mag = 2 * 0.11 * (0.40 - 2e-4 * 100.0) * 4830.0 * (1 - math.sqrt(0.75))
    assert slip_torque_nm(x, slip, 4.2, P) == pytest.approx(mag, rel=1e-12)
    assert slip_torque_nm(x, -slip, 4.2, P) == pytest.approx(-mag, rel=1e-12)
    assert slip_torque_nm(x, 0.0, 4.2, P) == 0.0


def test_kiss_point_schedule_drift_and_list():
    drift = ClutchParams(kiss_point_mm=4.2, kiss_point_drift_mm=0.05)
    assert [round(drift.kiss_point_for(k), 12) for k in range(5)] == [4.2, 4.25, 4.3, 4.35, 4.4]
    listed = ClutchParams(kiss_points_mm=(4.2, 4.5, 4.1))
    assert [listed.kiss_point_for(k) for k in range(5)] == [4.2, 4.5, 4.1, 4.1, 4.1]
    with pytest.raises(ValueError, match="kiss_point_drift_mm"):
        ClutchParams(kiss_point_drift_mm=1.0).kiss_point_for(3)  # 7.2 mm > x_cls
    with pytest.raises(ValueError, match=r"kiss_points_mm\[1\]"):
        ClutchParams(kiss_points_mm=(4.2, 7.5))


def test_both_torques_at_once_equal_the_single_functions_exactly():
    """The plant's per-step `clutch_torques_nm` is (1) and its lock capacity, bit for bit."""
    from hil.plant.clutch import clutch_torques_nm, slip_torque_magnitude_nm

    params = ClutchParams(beta_s_rad=1e-3, mu_sat_min=0.25)  # the saturation is reached too
    for x in (0.0, 4.2, 4.2001, 5.0, 6.9, 7.0, 9.0):
        for slip in (-400.0, -3.0, 0.0, 2.5, 150.0, 900.0):
            got = clutch_torques_nm(x, slip, 4.2, params)
            want = (
                slip_torque_magnitude_nm(x, slip, 4.2, params),
                lock_capacity_nm(x, 4.2, params),
            )
            assert got == want, (x, slip)
