"""Dry-clutch torque characteristic, paper eqs. (1)-(3). Pure scalar functions.

T_fc = n R_mu(w_fc) F_fc(x_to)                                           (1)
F_fc(x_to) = F_max (1 - sqrt(1 - ((x_to - x_cnt) / (x_cls - x_cnt))^2))  (2)
R_mu(w_fc) = R sat(mu - beta |w_fc|)                                      (3)

(2) holds for x_cnt <= x_to <= x_cls; F_fc = 0 below the kiss-point x_cnt and F_max from the
closing point x_cls on. sat(z) = min(max(z, mu_sat_min), mu) (see ``ClutchParams``). While
slipping the transmitted torque opposes the slip w_fc = w_e - w_c; while locked the clutch
holds any torque up to its capacity n R mu F_fc(x_to).
"""

from __future__ import annotations

import math
from math import sqrt as _sqrt

from hil.plant.params import ClutchParams


def cushion_force_n(
    x_to_mm: float, kiss_point_mm: float, close_point_mm: float, force_max_n: float
) -> float:
    """Axial cushion-spring reaction F_fc(x_to) of eq. (2) [N]."""
    if not close_point_mm > kiss_point_mm:
        raise ValueError(
            f"close_point_mm={close_point_mm!r}: must exceed kiss_point_mm={kiss_point_mm!r}"
        )
    if x_to_mm <= kiss_point_mm:
        return 0.0
    if x_to_mm >= close_point_mm:
        return force_max_n
    u = (x_to_mm - kiss_point_mm) / (close_point_mm - kiss_point_mm)
    return force_max_n * (1.0 - math.sqrt(1.0 - u * u))


def friction_coefficient(slip_rad_s: float, params: ClutchParams) -> float:
    """sat(mu - beta |w_fc|) of eq. (3) with sat limits [mu_sat_min, mu]."""
    mu = params.mu
    z = mu - params.beta_s_rad * abs(slip_rad_s)
    z = params.mu_sat_min if z < params.mu_sat_min else z  # min(max(z, lo), mu), written out
    return mu if mu < z else z


def friction_radius_m(slip_rad_s: float, params: ClutchParams) -> float:
    """R_mu(w_fc) of eq. (3) [m]."""
    return params.radius_m * friction_coefficient(slip_rad_s, params)


def slip_torque_magnitude_nm(
    x_to_mm: float, slip_rad_s: float, kiss_point_mm: float, params: ClutchParams
) -> float:
    """|T_fc| of eq. (1) while slipping at ``slip_rad_s`` [Nm]."""
    force = cushion_force_n(
        x_to_mm, kiss_point_mm, params.close_point_mm, params.cushion_force_max_n
    )
    return params.n_pairs * friction_radius_m(slip_rad_s, params) * force


def slip_torque_nm(
    x_to_mm: float, slip_rad_s: float, kiss_point_mm: float, params: ClutchParams
) -> float:
    """Signed clutch torque while slipping: it opposes the slip (positive for w_e > w_c)."""
    mag = slip_torque_magnitude_nm(x_to_mm, slip_rad_s, kiss_point_mm, params)
    if slip_rad_s > 0.0:
        return mag
    if slip_rad_s < 0.0:
        return -mag
    return 0.0


def lock_capacity_nm(x_to_mm: float, kiss_point_mm: float, params: ClutchParams) -> float:
    """Largest |T_fc| the locked clutch can hold: n R mu F_fc(x_to) [Nm] (eq. (1) at zero slip)."""
    return slip_torque_magnitude_nm(x_to_mm, 0.0, kiss_point_mm, params)


def clutch_torques_nm(
    x_to_mm: float, slip_rad_s: float, kiss_point_mm: float, params: ClutchParams
) -> tuple[float, float]:
    """(`slip_torque_magnitude_nm`, `lock_capacity_nm`) at one position, F_fc of (2) once."""
    return ClutchTorques(params)(x_to_mm, slip_rad_s, kiss_point_mm)


class ClutchTorques:
    """`clutch_torques_nm` of one `ClutchParams`, its zero-slip factor n R_mu(0) computed once.

    The call is `cushion_force_n`, `friction_radius_m` and the two products written out with
    the parameters read once (the same operations: the plant calls it at every 1 ms step).
    """

    __slots__ = ("params", "_n", "_n_r0", "_close", "_f_max", "_mu", "_beta", "_mu_min", "_r")

    def __init__(self, params: ClutchParams) -> None:
        self.params = params
        self._n = params.n_pairs
        self._n_r0 = params.n_pairs * friction_radius_m(0.0, params)
        self._close, self._f_max = params.close_point_mm, params.cushion_force_max_n
        self._mu, self._beta, self._mu_min = params.mu, params.beta_s_rad, params.mu_sat_min
        self._r = params.radius_m

    @property
    def closed_capacity_nm(self) -> float:
        """The capacity from the closing point on: n R_mu(0) F_max, as the call computes it."""
        return self._n_r0 * self._f_max

    @property
    def zero_slip_factor(self) -> float:
        """n R_mu(0): the lock capacity is this times F_fc (`lock_capacity_nm`)."""
        return self._n_r0

    def __call__(
        self, x_to_mm: float, slip_rad_s: float, kiss_point_mm: float
    ) -> tuple[float, float]:
        close = self._close
        if not close > kiss_point_mm:
            cushion_force_n(x_to_mm, kiss_point_mm, close, self._f_max)  # raises the error
        if x_to_mm <= kiss_point_mm:  # open: both products are exactly zero
            return 0.0, 0.0
        if x_to_mm >= close:
            force = self._f_max
        else:
            u = (x_to_mm - kiss_point_mm) / (close - kiss_point_mm)
            force = self._f_max * (1.0 - _sqrt(1.0 - u * u))
            if force == 0.0:
                return 0.0, 0.0
        mu, mu_min = self._mu, self._mu_min
        z = mu - self._beta * abs(slip_rad_s)
        z = mu_min if z < mu_min else z
        z = mu if mu < z else z
        return self._n * (self._r * z) * force, self._n_r0 * force
