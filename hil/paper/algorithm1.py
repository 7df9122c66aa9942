"""Algorithm 1 of the paper as written: the trust-region iteration (17)-(20), nothing added.

Rig code, for the comparison of `hil reproduce` (the TCU runs the firmware's
`firmware_sim.tcu.kisspoint.trust_region_kisspoint`, which adds a zero-gradient probe and
more; see below). On the samples r_i(c) = T_a(x_i, c, w_i) - T_hat_i of (16), with
f(c) = 1/2 sum_i r_i(c)^2 the least-squares objective of (17) ("minimize er"), from a start
c_1 and R_1 > 0 (step 7), each iteration k:

- 8.1: solves (19), min psi_k(s) = g_k s + 1/2 H_k s^2 over |s| <= R_k, exactly
  (`solve_subproblem`), with the gradient g_k = sum r_i J_i and the exact Hessian
  H_k = sum (J_i^2 + r_i T''_i) of (18) (J_i = dT_a/dc, T''_i = d2T_a/dc2,
  `kisspoint_second_derivative`); the trust region only, not the bounds of (17);
- 8.2: update (20): c_k+1 = c_k if f(c_k) <= f(c_k + s_k) or c_k + s_k is outside
  [l_lo, l_up], else c_k + s_k;
- 8.3: r_k = (f(c_k) - f(c_k + s_k)) / (-psi_k(s_k)) and R_k+1 in [.25 |s_k|, .5 R_k] if
  r_k < .25, in [R_k, 2 R_k] otherwise (`new_radius`);
- 8.4: g_k, H_k at the new iterate.

Where the paper leaves a choice open, the one taken (and nothing else):

- the ratio of 8.3 is printed with psi_k(s_k) as denominator, which is <= 0 for the step that
  solves (19): read literally every decrease would give r_k < 0 and shrink the radius, against
  the text ("a sufficient reduction in er, then R_k can be increased"); the standard predicted
  reduction -psi_k(s_k) is used;
- a step outside [l_lo, l_up] is kept out by (20) without evaluating er there (the model (16a)
  is undefined for c >= x_cls); its r_k is undefined (recorded as NaN) and counts as < .25;
- where in the intervals of 8.3 the radius goes: `Algorithm1Params.shrink_position` and
  `grow_position` (0 = the lower end, 1 = the upper end);
- "while (Not converged)": converged when the step s_k solving (19) is at most step_tol_mm
  (the same tolerance as the firmware); a flat model (g_k = H_k = 0, e.g. a start at l_up with
  no sample beyond it) is solved by every s, and the minimum-norm solution s_k = 0 is taken: the
  start is a stationary point and the algorithm stops there (the firmware probes instead);
- the loop is bounded by `Algorithm1Params.max_iterations` (status MAX_ITERATIONS).

Not in the paper, hence not here (all in the firmware): the zero-gradient probe, steps
truncated to the bounds, the Gauss-Newton Hessian, the radius cap and its rule "double only
when r_k > .75 at the radius", the excitation and standard-deviation checks. The samples are
selected as for the firmware and the LM baseline (`kisspoint.select_samples`: slip phase,
below x_cls - xcls_margin_mm), so all three minimise the same objective on the same data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_sim._checks import require, require_count, require_finite
from firmware_sim.tcu.clutch_map import ClutchMapParams
from firmware_sim.tcu.kisspoint import (
    IdentParams,
    IdentResult,
    IdentStatus,
    IdentWindow,
    kisspoint_residuals_nm,
    residual_rms_and_std_mm,
    select_samples,
)

__all__ = [
    "RADIUS_CHOICES",
    "Algorithm1Params",
    "algorithm1_kisspoint",
    "kisspoint_second_derivative",
    "new_radius",
    "solve_subproblem",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Algorithm1Params:
    """The choices Algorithm 1 leaves open (bounds, R_1 and the tolerance: `IdentParams`).

    shrink_position: where R_k+1 lies in [.25 |s_k|, .5 R_k] when r_k < .25 (0 = .25 |s_k|,
        the lower end; 1 = .5 R_k) [-].
    grow_position: where R_k+1 lies in [R_k, 2 R_k] otherwise (0 = R_k; 1 = 2 R_k) [-].
    max_iterations: bound on the "while (Not converged)" loop (trial steps) [-].
    """

    shrink_position: float = 0.0
    grow_position: float = 1.0
    max_iterations: int = 50

    def __post_init__(self) -> None:
        for name in ("shrink_position", "grow_position"):
            value = require_finite(name, getattr(self, name))
            require(0.0 <= value <= 1.0, name, value, "lie in [0, 1]")
        require_count("max_iterations", self.max_iterations, 1)


#: The ends of the intervals of step 8.3, every combination: (label, parameters).
RADIUS_CHOICES: tuple[tuple[str, Algorithm1Params], ...] = tuple(
    (f"shrink to {shrink_label}, grow to {grow_label}", Algorithm1Params(shrink, grow))
    for shrink, shrink_label in ((0.0, ".25|s_k|"), (1.0, ".5 R_k"))
    for grow, grow_label in ((0.0, "R_k"), (1.0, "2 R_k"))
)


def kisspoint_second_derivative(
    kisspoint_mm: float, window: IdentWindow, x_cls_mm: float
) -> FloatArray:
    """T''_i = d2 T_a(x_i, c) / dc2 of (16a) per sample [Nm/mm^2].

    With u = (x - c) / (x_cls - c) and C the capacity n R sat(mu - beta|w|) F:
    T'' = -C / (x_cls - c)^2 ((2u - 1) sqrt((1 - u) / (1 + u)) + u sqrt(1 - u^2) / (1 + u)^2)
    for 0 < u < 1, and 0 where the model is flat (u <= 0: pads apart; u >= 1: fully closed).
    """
    span = x_cls_mm - kisspoint_mm
    u = (window.x_mm - kisspoint_mm) / span
    inside = (u > 0.0) & (u < 1.0)
    v = np.where(inside, u, 0.5)
    shape = (2.0 * v - 1.0) * np.sqrt((1.0 - v) / (1.0 + v)) + v * np.sqrt(1.0 - v * v) / (
        1.0 + v
    ) ** 2
    return np.where(inside, -window.capacity_nm / span**2 * shape, 0.0)


def solve_subproblem(g: float, h: float, radius: float) -> float:
    """The exact minimiser of (19) in 1-D: min g s + 1/2 h s^2 over |s| <= radius.

    h > 0: the Newton step -g/h clipped to the radius. h <= 0: an end of the interval, the one
    downhill (-radius if g > 0, +radius if g < 0); g = 0 and h < 0 (both ends equal): -radius;
    g = h = 0 (every s minimises): 0, the minimum-norm solution.
    """
    if h > 0.0:
        return min(max(-g / h, -radius), radius)
    if g > 0.0:
        return -radius
    if g < 0.0:
        return radius
    return -radius if h < 0.0 else 0.0


def new_radius(radius: float, step: float, ratio: float, params: Algorithm1Params) -> float:
    """Step 8.3: R_k+1 in [.25 |s_k|, .5 R_k] if r_k < .25 (or undefined), else [R_k, 2 R_k]."""
    if not ratio >= 0.25:  # also NaN: a step outside the bounds
        low, high = 0.25 * abs(step), 0.5 * radius
        return low + params.shrink_position * (high - low)
    return radius + params.grow_position * radius


@dataclass
class _State:
    c: float
    f: float
    g: float
    h: float


@dataclass
class _Trace:
    """Iterates c_1, c_2, ...; and per iteration R_k, s_k and r_k (NaN: undefined)."""

    history: list[float]
    radii: list[float] = field(default_factory=list)
    steps: list[float] = field(default_factory=list)
    ratios: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class _Problem:
    """The fixed data of one run: the selected samples, the model and the bounds."""

    window: IdentWindow
    clutch: ClutchMapParams
    x_cls: float
    ident: IdentParams

    def evaluate(self, c: float) -> _State:
        """f, g_k and the exact H_k of (18) at c."""
        r, j = kisspoint_residuals_nm(c, self.window, self.clutch, self.x_cls)
        t2 = kisspoint_second_derivative(c, self.window, self.x_cls)
        return _State(c, 0.5 * float(r @ r), float(r @ j), float(j @ j + r @ t2))

    def result(
        self, c: float, status: IdentStatus, trace: _Trace, nfev: int, message: str
    ) -> IdentResult:
        if self.window.n:
            r, j = kisspoint_residuals_nm(c, self.window, self.clutch, self.x_cls)
            rms, std = residual_rms_and_std_mm(r, j)
        else:
            rms, std = math.nan, math.inf
        return IdentResult(
            estimate_mm=c,
            status=status,
            iterations=len(trace.steps),
            history_mm=tuple(trace.history),
            radius_history_mm=tuple(trace.radii),
            step_history_mm=tuple(trace.steps),
            ratio_history=tuple(trace.ratios),
            residual_rms_nm=rms,
            estimate_std_mm=std,
            n_samples=self.window.n,
            n_function_evals=nfev,
            n_jacobian_evals=nfev,
            at_bound=c <= self.ident.lower_mm or c >= self.ident.upper_mm,
            start_mm=trace.history[0],
            message=message,
        )


def algorithm1_kisspoint(
    x_mm: ArrayLike,
    slip_rad_s: ArrayLike,
    torque_hat_nm: ArrayLike,
    start_mm: float,
    ident: IdentParams | None = None,
    clutch: ClutchMapParams | None = None,
    params: Algorithm1Params | None = None,
) -> IdentResult:
    """Algorithm 1 as written (module docs) from start_mm on one set of slip-phase samples.

    ident gives the bounds [l_lo, l_up], R_1 (initial_radius_mm), the tolerance (step_tol_mm)
    and the sample selection. start_mm must lie in the bounds. Status CONVERGED, MAX_ITERATIONS
    or NO_DATA; iterations = trial steps (subproblems (19) whose step was judged by (20)).
    """
    ident = IdentParams() if ident is None else ident
    clutch = ClutchMapParams() if clutch is None else clutch
    params = Algorithm1Params() if params is None else params
    lo, up = ident.lower_mm, ident.upper_mm
    start = require_finite("start_mm", start_mm)
    require(lo <= start <= up, "start_mm", start, f"lie in the bounds [{lo}, {up}] mm")
    window = select_samples(x_mm, slip_rad_s, torque_hat_nm, ident, clutch)
    problem = _Problem(window, clutch, ident.x_cls(clutch), ident)
    trace = _Trace([start])
    if window.n == 0:
        return problem.result(start, IdentStatus.NO_DATA, trace, 0, "no usable samples")
    state = problem.evaluate(start)
    radius, nfev = ident.initial_radius_mm, 1
    status, message = IdentStatus.MAX_ITERATIONS, f"not converged in {params.max_iterations}"
    while len(trace.steps) < params.max_iterations:
        s = solve_subproblem(state.g, state.h, radius)  # 8.1
        if abs(s) <= ident.step_tol_mm:
            status = IdentStatus.CONVERGED
            flat = state.g == 0.0 and state.h == 0.0
            message = "stationary: flat objective (g = H = 0), s = 0" if flat else "step below tol"
            break
        psi = state.g * s + 0.5 * state.h * s * s
        trial = state.c + s
        ratio = math.nan  # (20): outside [l_lo, l_up] the step is kept out, er not evaluated
        if lo <= trial <= up:
            trial_state = problem.evaluate(trial)
            nfev += 1
            if psi < 0.0:
                ratio = (state.f - trial_state.f) / -psi
            if trial_state.f < state.f:  # 8.2, (20)
                state = trial_state
        trace.radii.append(radius)
        trace.steps.append(s)
        trace.ratios.append(ratio)
        trace.history.append(state.c)
        radius = new_radius(radius, s, ratio, params)  # 8.3
    return problem.result(state.c, status, trace, nfev, message)
