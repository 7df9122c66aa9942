"""Dry-clutch torque map (1)-(3) of the paper, its kiss-point derivative and its inverse.

The transmitted torque as a function of the throwout-bearing position x_to, the kiss-point
x_cnt and the slip speed w_fc is (equations (1)-(3), the same expression as (16a)):

    T_fc = n R_mu(w_fc) F_fc(x_to)                                                  (1)
    F_fc = F (1 - sqrt(1 - u^2)),   u = (x_to - x_cnt) / (x_cls - x_cnt)            (2)
    R_mu = R sat(mu - beta |w_fc|)                                                  (3)

with u clipped to [0, 1]: no torque below the kiss-point (the pads are apart), the full cushion
force F above x_cls (the cushion spring is flat). `sat` limits the friction coefficient to
[mu_sat_min, mu] (as the plant model does; in a launch, |w_fc| <= ~150 rad/s, the lower limit
is never reached). The capacity at zero slip is n R mu F (425 Nm with the nominal parameters).

The kiss-point enters both the numerator and the denominator of u, so

    du/dx_cnt = (x_to - x_cls) / (x_cls - x_cnt)^2 = -(1 - u) / (x_cls - x_cnt)
    dT/dx_cnt = -n R_mu F / (x_cls - x_cnt) * u sqrt((1 - u) / (1 + u))

which, unlike the slope in x_to (~ 1/sqrt(1 - u^2)), stays bounded up to x_cls. That is what
the identification (17)-(20) uses; see `clutch_torque_dkiss_nm_per_mm`.

The inverse map `throwout_for_torque_mm` turns a torque set-point into a throwout-bearing
command: u = sqrt(f (2 - f)) with f = T / capacity, a standby position a small gap below the
kiss-point for T <= 0, and x_cls for T >= capacity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_sim._checks import (
    require,
    require_count,
    require_finite,
    require_non_negative,
    require_positive,
    require_ranges,
    with_ranges,
)

__all__ = [
    "ClutchMapParams",
    "friction_coefficient",
    "clutch_capacity_nm",
    "cushion_force_n",
    "clutch_torque_nm",
    "clutch_torque_dkiss_nm_per_mm",
    "clutch_torque_and_dkiss",
    "clutch_torque_kernel",
    "throwout_for_torque_mm",
    "clutch_torque_scalar_nm",
    "throwout_for_torque_scalar_mm",
]

FloatArray = NDArray[np.float64]


@with_ranges(
    {
        "n_pairs": (1, 12),
        "radius_m": (0.03, 0.4),
        "mu": (0.05, 1.0),
        "beta_s_per_rad": (0.0, 0.01),
        "force_max_n": (100.0, 100_000.0),
        "x_cls_mm": (0.1, 50.0),
        "stroke_max_mm": (0.1, 50.0),
        "mu_sat_min": (0.0, 1.0),
    }
)
@dataclass(frozen=True)
class ClutchMapParams:
    """Parameters of the clutch torque map (1)-(3).

    n_pairs: number of friction contact pairs n (2 for a single dry clutch disc).
    radius_m: equivalent friction radius R [m].
    mu: static friction coefficient mu (at zero slip) [-].
    beta_s_per_rad: slip-speed sensitivity beta of the friction coefficient [s/rad].
    force_max_n: maximum cushion-spring reaction F [N], reached at x_cls.
    x_cls_mm: throwout position x_cls at which the cushion spring is fully compressed [mm].
    stroke_max_mm: end of the throwout-bearing stroke [mm] (the stroke is 0..stroke_max_mm).
    mu_sat_min: lower limit of sat() in (3) [-].
    """

    n_pairs: int = 2
    radius_m: float = 0.11
    mu: float = 0.40
    beta_s_per_rad: float = 2e-4
    force_max_n: float = 4830.0
    x_cls_mm: float = 7.0
    stroke_max_mm: float = 10.0
    mu_sat_min: float = 0.20

    def __post_init__(self) -> None:
        require_count("n_pairs", self.n_pairs, 1)
        require_positive("radius_m", self.radius_m)
        require_positive("mu", self.mu)
        require_non_negative("beta_s_per_rad", self.beta_s_per_rad)
        require_positive("force_max_n", self.force_max_n)
        require_positive("x_cls_mm", self.x_cls_mm)
        require_positive("stroke_max_mm", self.stroke_max_mm)
        require_non_negative("mu_sat_min", self.mu_sat_min)
        if self.mu_sat_min > self.mu:
            raise ValueError(f"mu_sat_min ({self.mu_sat_min!r}) must not exceed mu ({self.mu!r})")
        if self.x_cls_mm > self.stroke_max_mm:
            raise ValueError(
                f"x_cls_mm ({self.x_cls_mm!r}) must not exceed stroke_max_mm "
                f"({self.stroke_max_mm!r})"
            )
        require_ranges(self, qualified=False)

    @property
    def capacity_locked_nm(self) -> float:
        """Torque capacity at zero slip, n R mu F [Nm]."""
        return self.n_pairs * self.radius_m * self.mu * self.force_max_n


def _as_float_array(name: str, value: ArrayLike) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def _check_kisspoint(kisspoint: FloatArray, x_cls: FloatArray | float) -> None:
    if np.any(kisspoint < 0.0) or np.any(kisspoint >= x_cls):
        raise ValueError(
            f"kisspoint_mm must lie in [0, x_cls_mm) = [0, {x_cls!r}), got {kisspoint!r}"
        )


def friction_coefficient(
    slip_rad_s: ArrayLike, p: ClutchMapParams, friction_scale: float = 1.0
) -> FloatArray:
    """Friction coefficient sat(s mu - beta |w_fc|) of (3), saturated to [mu_sat_min, s mu].

    friction_scale s scales the static coefficient (an identified friction drift, see
    `firmware_sim.tcu.clutch_fit`); beta and mu_sat_min stay as they are.
    """
    slip = _as_float_array("slip_rad_s", slip_rad_s)
    mu = p.mu * friction_scale
    return np.minimum(np.maximum(mu - p.beta_s_per_rad * np.abs(slip), p.mu_sat_min), mu)


def clutch_capacity_nm(
    slip_rad_s: ArrayLike, p: ClutchMapParams, friction_scale: float = 1.0
) -> FloatArray:
    """Torque the clutch transmits with the cushion spring flat: n R sat(s mu - beta|w|) F [Nm]."""
    gain = p.n_pairs * p.radius_m * p.force_max_n
    return gain * friction_coefficient(slip_rad_s, p, friction_scale)


def _normalised_position(
    x_mm: ArrayLike, kisspoint_mm: ArrayLike, x_cls_mm: ArrayLike | None, p: ClutchMapParams
) -> tuple[FloatArray, FloatArray, FloatArray | float]:
    x = _as_float_array("x_mm", x_mm)
    c = _as_float_array("kisspoint_mm", kisspoint_mm)
    x_cls = p.x_cls_mm if x_cls_mm is None else _as_float_array("x_cls_mm", x_cls_mm)
    _check_kisspoint(c, x_cls)
    return x, c, x_cls


def clutch_torque_kernel(
    x_mm: FloatArray,
    kisspoint_mm: float | FloatArray,
    capacity_nm: FloatArray | float,
    x_cls_mm: FloatArray | float,
) -> tuple[FloatArray, FloatArray]:
    """(T_fc, dT_fc/dx_cnt) of (1)-(2)/(16a) from the capacity n R sat(mu - beta|w|) F.

    The inner-loop kernel shared by the public functions and the identification: no input
    checks (the callers validate once), kiss-point below x_cls assumed. Returns the torque
    capacity (1 - sqrt(1 - u^2)) [Nm] and its kiss-point derivative
    -capacity / (x_cls - x_cnt) * u sqrt((1 - u) / (1 + u)) [Nm/mm].
    """
    span = x_cls_mm - kisspoint_mm
    u = np.minimum(np.maximum((x_mm - kisspoint_mm) / span, 0.0), 1.0)  # np.clip, less overhead
    torque = capacity_nm * (1.0 - np.sqrt(1.0 - u * u))
    dkiss = -capacity_nm / span * u * np.sqrt((1.0 - u) / (1.0 + u))
    return torque, dkiss


def cushion_force_n(
    x_mm: ArrayLike,
    kisspoint_mm: ArrayLike,
    p: ClutchMapParams,
    x_cls_mm: ArrayLike | None = None,
) -> FloatArray:
    """Cushion-spring axial reaction F_fc(x_to) of (2) [N]; 0 below x_cnt, F above x_cls.

    x_cls_mm overrides p.x_cls_mm (scalar or per sample); the data generator uses it to put
    noise on x_cls as in the paper's Fig. 2.
    """
    x, c, x_cls = _normalised_position(x_mm, kisspoint_mm, x_cls_mm, p)
    force, _ = clutch_torque_kernel(x, c, p.force_max_n, x_cls)
    return force


def clutch_torque_and_dkiss(
    x_mm: ArrayLike,
    kisspoint_mm: ArrayLike,
    slip_rad_s: ArrayLike,
    p: ClutchMapParams,
    x_cls_mm: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """(clutch_torque_nm, clutch_torque_dkiss_nm_per_mm) in one evaluation."""
    x, c, x_cls = _normalised_position(x_mm, kisspoint_mm, x_cls_mm, p)
    return clutch_torque_kernel(x, c, clutch_capacity_nm(slip_rad_s, p), x_cls)


def clutch_torque_nm(
    x_mm: ArrayLike,
    kisspoint_mm: ArrayLike,
    slip_rad_s: ArrayLike,
    p: ClutchMapParams,
    x_cls_mm: ArrayLike | None = None,
) -> FloatArray:
    """Transmitted clutch torque magnitude T_fc of (1)-(3), i.e. the model (16a) [Nm].

    Vectorised over x_mm, kisspoint_mm, slip_rad_s (and x_cls_mm) with numpy broadcasting.
    Raises ValueError for non-finite inputs or a kiss-point outside [0, x_cls).
    """
    return clutch_torque_and_dkiss(x_mm, kisspoint_mm, slip_rad_s, p, x_cls_mm)[0]


def clutch_torque_dkiss_nm_per_mm(
    x_mm: ArrayLike,
    kisspoint_mm: ArrayLike,
    slip_rad_s: ArrayLike,
    p: ClutchMapParams,
    x_cls_mm: ArrayLike | None = None,
) -> FloatArray:
    """Derivative dT_fc/dx_cnt of (16a) with respect to the kiss-point [Nm/mm].

    dT/dx_cnt = -capacity / (x_cls - x_cnt) * u sqrt((1 - u) / (1 + u)), zero outside the
    contact range (u = 0 below the kiss-point, u = 1 at and above x_cls) and bounded inside
    (its maximum is about 0.30 capacity / (x_cls - x_cnt) at u ~ 0.62).
    """
    return clutch_torque_and_dkiss(x_mm, kisspoint_mm, slip_rad_s, p, x_cls_mm)[1]


def throwout_for_torque_mm(
    torque_nm: ArrayLike,
    kisspoint_mm: float,
    slip_rad_s: ArrayLike,
    p: ClutchMapParams,
    standby_gap_mm: float = 0.3,
) -> FloatArray:
    """Inverse of (1)-(2): the throwout-bearing position that transmits torque_nm [mm].

    - torque_nm <= 0: the standby position kisspoint_mm - standby_gap_mm (clipped at 0), so the
      actuator waits just short of contact;
    - 0 < torque_nm < capacity: x = x_cnt + sqrt(f (2 - f)) (x_cls - x_cnt), f = T / capacity,
      which is strictly increasing from x_cnt to x_cls;
    - torque_nm >= capacity (n R sat(mu - beta|w|) F): x_cls.

    The result is non-decreasing in torque_nm and lies in [0, min(x_cls, stroke_max_mm)].
    Vectorised over torque_nm and slip_rad_s.
    """
    torque = _as_float_array("torque_nm", torque_nm)
    require_non_negative("standby_gap_mm", standby_gap_mm)
    c = float(kisspoint_mm)
    if not (math.isfinite(c) and 0.0 <= c < p.x_cls_mm):
        raise ValueError(
            f"kisspoint_mm must lie in [0, x_cls_mm) = [0, {p.x_cls_mm!r}), got {kisspoint_mm!r}"
        )
    capacity = clutch_capacity_nm(slip_rad_s, p)
    # f = T / capacity in [0, 1]; a zero capacity (mu_sat_min = 0 at huge slip) gives f = 1.
    frac = np.minimum(np.maximum(torque, 0.0), capacity)
    frac = np.divide(frac, capacity, out=np.ones_like(frac), where=capacity > 0.0)
    u = np.sqrt(frac * (2.0 - frac))
    x = c + u * (p.x_cls_mm - c)
    x = np.where(torque > 0.0, x, max(c - standby_gap_mm, 0.0))
    return np.minimum(np.maximum(x, 0.0), p.stroke_max_mm)


# -- scalar forms for the TCU's 10 ms step: the same operations in the same order as the
# vectorised functions above (numpy and Python floats are both IEEE doubles, sqrt is correctly
# rounded in both), so the results are identical; only the numpy call overhead is gone.


def _scalar_inputs_ok(
    names: tuple[str, str, str],
    values: tuple[float, float, float],
    kisspoint_mm: float,
    x_cls_mm: float,
) -> None:
    """ValueError unless every value is a finite number and the kiss-point lies in [0, x_cls)."""
    for name, value in zip(names, values, strict=True):
        if type(value) is not float or not math.isfinite(value):  # a finite float passes at once
            require_finite(name, value)
    require(
        0.0 <= kisspoint_mm < x_cls_mm,
        "kisspoint_mm",
        kisspoint_mm,
        f"lie in [0, x_cls_mm) = [0, {x_cls_mm!r})",
    )


_TORQUE_ARGS = ("x_mm", "kisspoint_mm", "slip_rad_s")
_THROWOUT_ARGS = ("torque_nm", "kisspoint_mm", "slip_rad_s")


def _scalar_capacity_nm(slip_rad_s: float, p: ClutchMapParams, friction_scale: float) -> float:
    """`clutch_capacity_nm` of one slip: n R sat(s mu - beta |w|) F of (3) [Nm]."""
    mu_s = p.mu * friction_scale
    mu = min(max(mu_s - p.beta_s_per_rad * abs(slip_rad_s), p.mu_sat_min), mu_s)
    return p.n_pairs * p.radius_m * p.force_max_n * mu


def clutch_torque_scalar_nm(
    x_mm: float,
    kisspoint_mm: float,
    slip_rad_s: float,
    p: ClutchMapParams,
    friction_scale: float = 1.0,
) -> float:
    """`clutch_torque_nm` of one position, kiss-point and slip: T_fc of (1)-(3) [Nm], as a
    float (friction scale s as in `friction_coefficient`); the same ValueError for non-finite
    inputs or a kiss-point outside [0, x_cls)."""
    _scalar_inputs_ok(_TORQUE_ARGS, (x_mm, kisspoint_mm, slip_rad_s), kisspoint_mm, p.x_cls_mm)
    capacity = _scalar_capacity_nm(slip_rad_s, p, friction_scale)
    u = min(max((x_mm - kisspoint_mm) / (p.x_cls_mm - kisspoint_mm), 0.0), 1.0)
    return float(capacity * (1.0 - math.sqrt(1.0 - u * u)))


def throwout_for_torque_scalar_mm(
    torque_nm: float,
    kisspoint_mm: float,
    slip_rad_s: float,
    p: ClutchMapParams,
    standby_gap_mm: float = 0.3,
    friction_scale: float = 1.0,
) -> float:
    """`throwout_for_torque_mm` of one torque and slip: the inverse of (1)-(2) [mm], as a float
    (same cases, same errors; friction scale s as in `friction_coefficient`)."""
    _scalar_inputs_ok(
        _THROWOUT_ARGS, (torque_nm, kisspoint_mm, slip_rad_s), kisspoint_mm, p.x_cls_mm
    )
    require_non_negative("standby_gap_mm", standby_gap_mm)
    c = float(kisspoint_mm)
    if not torque_nm > 0.0:
        x = max(c - standby_gap_mm, 0.0)
    else:
        capacity = _scalar_capacity_nm(slip_rad_s, p, friction_scale)
        frac = min(max(torque_nm, 0.0), capacity)
        frac = frac / capacity if capacity > 0.0 else 1.0
        x = c + math.sqrt(frac * (2.0 - frac)) * (p.x_cls_mm - c)
    return float(min(max(x, 0.0), p.stroke_max_mm))
