"""Levenberg-Marquardt baseline for the kiss-point identification (17), for comparison.

Rig code, not firmware (the TCU runs `firmware_sim.tcu.kisspoint.trust_region_kisspoint`): used
by the tests, the benchmark and `hil reproduce`.

`scipy.optimize.least_squares(method="lm")` (MINPACK lmder) on exactly the residuals and the
Jacobian of the trust-region method (`kisspoint.kisspoint_residuals_nm`) over the same
selected samples (`kisspoint.select_samples`). LM is unconstrained: it ignores [l_lo, l_up].
The model (16a) is only defined for 0 <= c < x_cls, so the residual function evaluates it at c
clamped to [0, x_cls - 1e-6 mm] (with a zero Jacobian outside), and the estimate reported is
that clamped value. Iterations are reported honestly: MINPACK evaluates the Jacobian once per
outer iteration, so `iterations` = njev; `n_function_evals` = nfev (which includes the trial
evaluations of rejected damping parameters). No excitation check: a baseline does what it is
asked; NO_DATA when no sample is usable.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike

from firmware_sim._checks import require_finite, require_positive
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.kisspoint import (
    IdentParams,
    IdentResult,
    IdentStatus,
    kisspoint_residuals_nm,
    residual_rms_and_std_mm,
    select_samples,
)

__all__ = ["lm_kisspoint"]

_DOMAIN_MARGIN_MM = 1e-6


def lm_kisspoint(
    x_mm: ArrayLike,
    slip_rad_s: ArrayLike,
    torque_hat_nm: ArrayLike,
    start_mm: float,
    clutch: ClutchMapParams | None = None,
    x_cls_mm: float | None = None,
    params: IdentParams | None = None,
) -> IdentResult:
    """Fit the kiss-point with Levenberg-Marquardt from start_mm; see module docs.

    x_cls_mm overrides the model's x_cls (default: params.x_cls_mm, else clutch.x_cls_mm).
    params supplies the sample selection (slip threshold, x_cls margin) and the bounds used
    only to report `at_bound`; the defaults are IdentParams().
    """
    clutch = ClutchMapParams() if clutch is None else clutch
    params = IdentParams() if params is None else params
    if x_cls_mm is None:
        x_cls_mm = params.x_cls(clutch)
    require_positive("x_cls_mm", x_cls_mm)
    if x_cls_mm != params.x_cls(clutch):
        params = dataclasses.replace(params, x_cls_mm=x_cls_mm)
    require_finite("start_mm", start_mm)
    window = select_samples(x_mm, slip_rad_s, torque_hat_nm, params, clutch)
    c_max = x_cls_mm - _DOMAIN_MARGIN_MM
    start = min(max(float(start_mm), 0.0), c_max)

    def clamp(c: float) -> float:
        return min(max(c, 0.0), c_max)

    def fun(theta: np.ndarray) -> np.ndarray:
        r, _ = kisspoint_residuals_nm(clamp(float(theta[0])), window, clutch, x_cls_mm)
        return r

    def jac(theta: np.ndarray) -> np.ndarray:
        c = float(theta[0])
        if not 0.0 <= c <= c_max:
            return np.zeros((window.n, 1))
        _, j = kisspoint_residuals_nm(c, window, clutch, x_cls_mm)
        return j[:, None]

    def result(c: float, status: IdentStatus, nfev: int, njev: int, msg: str) -> IdentResult:
        if window.n:
            r, j = kisspoint_residuals_nm(c, window, clutch, x_cls_mm)
            rms, std = residual_rms_and_std_mm(r, j)
        else:
            rms, std = math.nan, math.inf
        return IdentResult(
            estimate_mm=c,
            status=status,
            iterations=njev,
            history_mm=(start, c) if njev else (start,),
            radius_history_mm=(),
            step_history_mm=(),
            ratio_history=(),
            residual_rms_nm=rms,
            estimate_std_mm=std,
            n_samples=window.n,
            n_function_evals=nfev,
            n_jacobian_evals=njev,
            at_bound=c <= params.lower_mm or c >= params.upper_mm,
            start_mm=start,
            message=msg,
        )

    if window.n == 0:
        return result(start, IdentStatus.NO_DATA, 0, 0, "no usable samples")
    sol = scipy.optimize.least_squares(fun, np.array([start]), jac=jac, method="lm")
    status = IdentStatus.CONVERGED if sol.status > 0 else IdentStatus.MAX_ITERATIONS
    njev = int(sol.njev) if sol.njev is not None else 0
    return result(clamp(float(sol.x[0])), status, int(sol.nfev), njev, str(sol.message))
