"""Kiss point and friction scale together: Algorithm 1's bounded trust region in two dimensions.

The paper identifies the kiss point c alone (17)-(20); a friction coefficient that drifts (heat,
wear, the facings' bedding) is then absorbed into c. Here theta = (c, s) with the friction
scale s = mu / mu_nominal of (3) (beta and the saturation unchanged), so the model (16a) is

    T_a(x, c, s, w) = n R sat(s mu - beta |w|) F (1 - sqrt(1 - u^2)),  u = (x - c) / (x_cls - c),

and (17) becomes: minimise f = 1/2 sum r_i^2 + 1/2 (prior terms), r_i = T_a(x_i, c, s, w_i) - T_hat_i,
subject to c in [c_lo, c_up], s in [s_lo, s_up] (docs/paper-deviations.md).

Each iteration, as `firmware_sim.tcu.kisspoint.trust_region_kisspoint` (Algorithm 1 step 8):

- the quadratic model (18)-(19) psi(d) = g'd + 1/2 d'Hd with the Gauss-Newton H = J'J;
- the subproblem (19) on the box |d_c| <= R, |d_s| <= R s_per_mm (a scaled infinity-norm trust
  region) intersected with the bounds, solved exactly (`box_qp_2d`), so iterates never leave
  the bounds (the interior variant of (20));
- acceptance by (20) (the step only if it lowers f) and the radius update of step 8.3;
- converged when the projected Gauss-Newton step is below the tolerances.

A prior (`FitPrior`) adds the residuals (c - c0) sigma_T / sigma_c and (s - s0) sigma_T / sigma_s:
what a stop's learning knows enters the next fit as a measurement of its own (a maximum a
posteriori estimate), so a window with little excitation of one parameter leaves it where the
prior has it. No sample in contact (every model torque zero, the model too low): a probing step
of the full radius towards lower kiss points, as in the 1-D method.

The standard deviations are those of the Gauss-Newton covariance sigma^2 (J'J)^-1 with sigma^2
the residual variance of the samples. Pure functions of their arguments, no state; a C port
needs only 2x2 algebra.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_sim._checks import (
    require,
    require_below,
    require_count,
    require_positive,
    require_ranges,
    with_ranges,
)
from firmware_sim.tcu.clutch_map import ClutchMapParams, clutch_torque_kernel
from firmware_sim.values import IdentStatus

__all__ = ["ClutchFit", "ClutchFitParams", "FitPrior", "box_qp_2d", "fit_clutch"]

FloatArray = NDArray[np.float64]


@with_ranges(
    {
        "kiss_lower_mm": (0.0, 50.0),
        "kiss_upper_mm": (0.0, 50.0),
        "scale_lower": (0.05, 10.0),
        "scale_upper": (0.05, 10.0),
        "max_iterations": (1, 1000),
        "initial_radius_mm": (1e-4, 50.0),
        "scale_per_mm": (1e-4, 10.0),
        "kiss_tol_mm": (1e-9, 1.0),
        "scale_tol": (1e-9, 1.0),
        "torque_noise_std_nm": (1e-3, 100.0),
    }
)
@dataclass(frozen=True)
class ClutchFitParams:
    """The bounded 2-D trust region.

    kiss_lower_mm, kiss_upper_mm / scale_lower, scale_upper: the bounds of c and s.
    max_iterations: subproblems (19) per fit. initial_radius_mm: R_1 [mm of c].
    scale_per_mm: the trust region's extent in s per mm of c (the scaling of the box).
    kiss_tol_mm, scale_tol: converged when the projected Gauss-Newton step is below both.
    torque_noise_std_nm: the per-sample noise of the torque estimate assumed by the prior's
        weights (a prior of std sigma_c weighs like a sample of std torque_noise_std_nm).
    """

    kiss_lower_mm: float = 3.0
    kiss_upper_mm: float = 6.0
    scale_lower: float = 0.6
    scale_upper: float = 1.6
    max_iterations: int = 12
    initial_radius_mm: float = 0.5
    scale_per_mm: float = 0.2
    kiss_tol_mm: float = 1e-3
    scale_tol: float = 1e-4
    torque_noise_std_nm: float = 1.0

    def __post_init__(self) -> None:
        require_ranges(self, qualified=False)
        require_below("kiss_lower_mm", self.kiss_lower_mm, "kiss_upper_mm", self.kiss_upper_mm)
        require_below("scale_lower", self.scale_lower, "scale_upper", self.scale_upper)
        require_count("max_iterations", self.max_iterations, 1)
        require_positive("initial_radius_mm", self.initial_radius_mm)


@dataclass(frozen=True)
class FitPrior:
    """What is known of (c, s) before the samples: mean and standard deviation of each."""

    kiss_mm: float
    scale: float
    kiss_std_mm: float
    scale_std: float

    def __post_init__(self) -> None:
        for name in ("kiss_mm", "scale", "kiss_std_mm", "scale_std"):
            value = getattr(self, name)
            require(math.isfinite(value), f"FitPrior.{name}", value, "be finite")
        require_positive("FitPrior.kiss_std_mm", self.kiss_std_mm)
        require_positive("FitPrior.scale_std", self.scale_std)


@dataclass(frozen=True)
class ClutchFit:
    """Outcome of one fit: the estimates, their standard deviations, how it ended."""

    kiss_mm: float
    scale: float
    status: IdentStatus
    iterations: int
    residual_rms_nm: float
    kiss_std_mm: float
    scale_std: float
    n_samples: int
    at_bound: bool
    message: str = ""


def box_qp_2d(
    g: tuple[float, float],
    h: tuple[tuple[float, float], tuple[float, float]],
    lo: tuple[float, float],
    hi: tuple[float, float],
) -> tuple[float, float]:
    """argmin g'd + 1/2 d'Hd over lo <= d <= hi for a symmetric positive semi-definite 2x2 H.

    Exact: the unconstrained minimiser if it lies in the box, else the best of the minimisers
    along the four edges (each a clipped 1-D minimiser, so the corners are among them).
    """
    (h00, h01), (_, h11) = h
    g0, g1 = g

    def q(d0: float, d1: float) -> float:
        return g0 * d0 + g1 * d1 + 0.5 * (h00 * d0 * d0 + 2.0 * h01 * d0 * d1 + h11 * d1 * d1)

    det = h00 * h11 - h01 * h01
    if h00 > 0.0 and det > 1e-12 * max(h00 * h11, 1e-300):
        d0 = (-g0 * h11 + g1 * h01) / det
        d1 = (-g1 * h00 + g0 * h01) / det
        if lo[0] <= d0 <= hi[0] and lo[1] <= d1 <= hi[1]:
            return d0, d1

    def best_1d(grad: float, curv: float, a: float, b: float) -> float:
        if curv > 0.0:
            return min(max(-grad / curv, a), b)
        return a if grad > 0.0 else b

    candidates = []
    for d0 in (lo[0], hi[0]):
        candidates.append((d0, best_1d(g1 + h01 * d0, h11, lo[1], hi[1])))
    for d1 in (lo[1], hi[1]):
        candidates.append((best_1d(g0 + h01 * d1, h00, lo[0], hi[0]), d1))
    return min(candidates, key=lambda d: q(*d))


@dataclass(frozen=True)
class _Problem:
    """The fixed data of one fit."""

    x_mm: FloatArray
    slip_abs: FloatArray
    torque_nm: FloatArray
    clutch: ClutchMapParams
    params: ClutchFitParams
    prior: FitPrior | None
    window: int = 1

    def _smooth(self, v: FloatArray) -> FloatArray:
        """The moving mean over `window` samples (what a windowed measurement sees)."""
        if self.window == 1:
            return v
        return np.convolve(v, np.full(self.window, 1.0 / self.window), mode="valid")

    @property
    def n(self) -> int:
        """Measurements (windowed: samples - window + 1)."""
        return self.torque_nm.size

    def evaluate(self, c: float, s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Residuals and their Jacobian columns in c and in s (prior rows appended)."""
        p = self.clutch
        mu_s = p.mu * s
        mu = np.minimum(np.maximum(mu_s - p.beta_s_per_rad * self.slip_abs, p.mu_sat_min), mu_s)
        # d mu / d s: mu where mu is not held at its lower limit
        dmu = np.where(mu_s - p.beta_s_per_rad * self.slip_abs > p.mu_sat_min, p.mu, 0.0)
        capacity = p.n_pairs * p.radius_m * p.force_max_n * mu
        torque, dkiss = clutch_torque_kernel(self.x_mm, c, capacity, p.x_cls_mm)
        dscale = self._smooth(torque * dmu / mu)
        dkiss = self._smooth(dkiss)
        r = self._smooth(torque) - self.torque_nm
        prior = self.prior
        if prior is None:
            return r, dkiss, dscale
        sigma = self.params.torque_noise_std_nm
        wc, ws = sigma / prior.kiss_std_mm, sigma / prior.scale_std
        r = np.r_[r, wc * (c - prior.kiss_mm), ws * (s - prior.scale)]
        return r, np.r_[dkiss, wc, 0.0], np.r_[dscale, 0.0, ws]


def _normal_equations(r: FloatArray, jc: FloatArray, js: FloatArray):
    g = (float(r @ jc), float(r @ js))
    h = ((float(jc @ jc), float(jc @ js)), (float(jc @ js), float(js @ js)))
    return g, h


def _bounds(c: float, s: float, params: ClutchFitParams, radius: float | None):
    lo = [params.kiss_lower_mm - c, params.scale_lower - s]
    hi = [params.kiss_upper_mm - c, params.scale_upper - s]
    if radius is not None:
        rs = radius * params.scale_per_mm
        lo, hi = [max(lo[0], -radius), max(lo[1], -rs)], [min(hi[0], radius), min(hi[1], rs)]
    return (lo[0], lo[1]), (hi[0], hi[1])


def _ratio(actual: float, predicted: float, probe: bool) -> float:
    """r_k of step 8.3 (as `kisspoint._ratio`): a flat model counts as met if f did not rise."""
    if probe or predicted <= 0.0:
        return 1.0 if actual >= 0.0 else 0.0
    return actual / predicted


def fit_clutch(
    x_mm: ArrayLike,
    slip_rad_s: ArrayLike,
    torque_hat_nm: ArrayLike,
    start: tuple[float, float],
    clutch: ClutchMapParams,
    params: ClutchFitParams | None = None,
    prior: FitPrior | None = None,
    window: int = 1,
) -> ClutchFit:
    """One bounded trust-region fit of (c, s) from `start` (projected onto the bounds).

    window > 1: each torque is a measurement of the clutch torque's mean over `window`
    consecutive samples of (x, slip) (a moving mean: len(torque) = len(x) - window + 1), and
    the model is averaged the same way; the samples must then be finite and consecutive.
    """
    params = ClutchFitParams() if params is None else params
    require_below("kiss_upper_mm", params.kiss_upper_mm, "x_cls_mm", clutch.x_cls_mm)
    require_count("window", window, 1)
    x = np.asarray(x_mm, dtype=np.float64).ravel()
    slip = np.abs(np.asarray(slip_rad_s, dtype=np.float64).ravel())
    torque = np.asarray(torque_hat_nm, dtype=np.float64).ravel()
    if not (x.size == slip.size == torque.size + window - 1):
        raise ValueError(
            f"x_mm, slip_rad_s, torque_hat_nm: lengths {x.size}, {slip.size}, {torque.size} "
            f"do not fit a window of {window}"
        )
    if window == 1:
        keep = np.isfinite(x) & np.isfinite(slip) & np.isfinite(torque)
        x, slip, torque = x[keep], slip[keep], torque[keep]
    elif not (np.isfinite(x).all() and np.isfinite(slip).all() and np.isfinite(torque).all()):
        raise ValueError("a windowed fit needs finite samples")
    problem = _Problem(x, slip, torque, clutch, params, prior, window)
    c = min(max(float(start[0]), params.kiss_lower_mm), params.kiss_upper_mm)
    s = min(max(float(start[1]), params.scale_lower), params.scale_upper)
    if not problem.n:
        return _result(problem, c, s, IdentStatus.NO_DATA, 0, "no usable samples")
    return _iterate(problem, c, s)


def _iterate(problem: _Problem, c: float, s: float) -> ClutchFit:
    params, n = problem.params, problem.n
    radius = params.initial_radius_mm
    r, jc, js = problem.evaluate(c, s)
    f = 0.5 * float(r @ r)
    for k in range(params.max_iterations + 1):
        g, h = _normal_equations(r, jc, js)
        # no sample in contact and the model too low: probe towards lower kiss points
        probe = not np.any(jc[:n]) and float(np.sum(r[:n])) < 0.0
        gn = box_qp_2d(g, h, *_bounds(c, s, params, None))
        if not probe and abs(gn[0]) <= params.kiss_tol_mm and abs(gn[1]) <= params.scale_tol:
            return _result(problem, c, s, IdentStatus.CONVERGED, k, "projected step below tol")
        if k == params.max_iterations:
            break
        lo, hi = _bounds(c, s, params, radius)
        d = (lo[0], 0.0) if probe else box_qp_2d(g, h, lo, hi)
        if d == (0.0, 0.0):
            return _result(problem, c, s, IdentStatus.CONVERGED, k, "no step within the bounds")
        psi = (
            g[0] * d[0]
            + g[1] * d[1]
            + 0.5 * (h[0][0] * d[0] ** 2 + 2.0 * h[0][1] * d[0] * d[1] + h[1][1] * d[1] ** 2)
        )
        c_trial = min(max(c + d[0], params.kiss_lower_mm), params.kiss_upper_mm)
        s_trial = min(max(s + d[1], params.scale_lower), params.scale_upper)
        r_t, jc_t, js_t = problem.evaluate(c_trial, s_trial)
        f_t = 0.5 * float(r_t @ r_t)
        ratio = _ratio(f - f_t, -psi, probe)
        # acceptance (20); a probe (the model zero everywhere) moves on while the samples' part
        # of f does not rise (the prior's part grows with every probe)
        data_flat = probe and float(r_t[:n] @ r_t[:n]) <= float(r[:n] @ r[:n])
        if f_t < f or data_flat:
            c, s, r, jc, js, f = c_trial, s_trial, r_t, jc_t, js_t, f_t
        step = max(abs(d[0]), abs(d[1]) / params.scale_per_mm)
        if ratio < 0.25:
            radius = 0.5 * step
        elif ratio > 0.75 and step >= 0.99 * radius:
            radius = 2.0 * radius
    message = f"not converged in {params.max_iterations} iterations"
    return _result(problem, c, s, IdentStatus.MAX_ITERATIONS, params.max_iterations, message)


def _result(
    problem: _Problem, c: float, s: float, status: IdentStatus, iterations: int, message: str
) -> ClutchFit:
    n, params = problem.n, problem.params
    std_c = std_s = math.inf
    rms = math.nan
    if n:
        r, jc, js = problem.evaluate(c, s)
        data = r[:n]
        rms = math.sqrt(float(data @ data) / n)
        sigma2 = float(data @ data) / max(n - 2, 1)
        _, (h0, h1) = _normal_equations(r, jc, js)
        det = h0[0] * h1[1] - h0[1] * h0[1]
        if det > 0.0:  # sigma^2 (J'J)^-1, the prior's rows included
            std_c = math.sqrt(max(sigma2 * h1[1] / det, 0.0))
            std_s = math.sqrt(max(sigma2 * h0[0] / det, 0.0))
    at_bound = c <= params.kiss_lower_mm or c >= params.kiss_upper_mm
    at_bound = at_bound or s <= params.scale_lower or s >= params.scale_upper
    return ClutchFit(c, s, status, iterations, rms, std_c, std_s, n, at_bound, message)
