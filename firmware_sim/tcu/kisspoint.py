"""Kiss-point identification by an interior trust-region method: (17)-(20), Algorithm 1.

Given slip-phase samples (throwout position x_i, slip speed w_i, estimated clutch torque
T_hat_i), the kiss-point c = x_cnt minimises the squared error between the model (16a) and the
estimate (16b) within bounds (17):

    minimise  f(c) = 1/2 sum_i r_i(c)^2,   r_i(c) = T_a(x_i, c, w_i) - T_hat_i,
    subject to  c in [l_lo, l_up].                                                  (17)

Each iteration k of `trust_region_kisspoint`:

- builds the quadratic model (18) psi_k(s) = g_k s + 1/2 H_k s^2 with the gradient
  g_k = sum r_i J_i and the Gauss-Newton Hessian H_k = sum J_i^2 >= 0, J_i = dT_a/dc (bounded,
  see `clutch_map.clutch_torque_dkiss_nm_per_mm`; the exact Hessian contains d2T_a/dc2, which
  is unbounded at x_cls and may be negative, so it is not used);
- solves the subproblem (19) exactly in 1-D on the interval |s| <= R_k intersected with the
  bounds, [max(-R_k, l_lo - c_k), min(R_k, l_up - c_k)], so iterates never leave [l_lo, l_up]
  (a truncated step: the interior variant of (19)-(20); the bound test of (20) never rejects);
- accepts the step by (20): c_k+1 = c_k + s_k only if it lowers f;
- updates the radius by step 8.3 with r_k = (f(c_k) - f(c_k + s_k)) / (-psi_k(s_k)):
  R_k+1 = 0.5 |s_k| (in [0.25 |s_k|, 0.5 R_k]) if r_k < 0.25, else 2 R_k if r_k > 0.75 and
  the step reached the radius, else R_k (in [R_k, 2 R_k]);
- stops when the projected Gauss-Newton step is below step_tol_mm (converged), or after
  max_iterations subproblems (MAX_ITERATIONS).

Worst cases handled:

- zero gradient at the start (e.g. a start at l_up with no sample beyond it: the model is 0
  for every sample, so g = H = 0 and psi is flat): a probing step of the full radius towards
  lower kiss-points (the model transmits too little torque), judged by the acceptance rule (20)
  like any other step; r_k counts as 1 if f fell or stayed flat (the radius doubles, so the
  probes reach l_lo within a few iterations) and as 0 if f rose (the radius halves);
- unbounded slope of (16a) in x near x_cls: samples with x > x_cls - xcls_margin_mm are left
  out (they carry the x_cls uncertainty amplified by 1/sqrt(1 - u^2) and, at and above x_cls,
  no information on c);
- too little excitation (too few slip-phase samples, no torque transmitted, a position span too
  small, or an estimate whose Gauss-Newton standard deviation is too large): status
  INSUFFICIENT_EXCITATION and the start (the last estimate) is returned unchanged;
- NaN/inf samples are rejected, as are samples outside the slip phase of a launch: only
  slip >= min_slip_rad_s (engine faster than the clutch) is kept. The model (16a) is a torque
  magnitude (|w| enters only the friction coefficient) while the estimate (16b) is signed, so a
  negative slip (a rolling re-launch, engine braking), with its negative torque estimate, would
  bias the fit.

`KissPointIdentifier` runs this each time a new slot of samples is complete, on a sliding
window, warm-started from the last accepted estimate.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_sim._checks import (
    is_finite_number,
    require,
    require_below,
    require_count,
    require_finite,
    require_non_negative,
    require_positive,
    require_ranges,
    with_ranges,
)
from firmware_sim.tcu.clutch_map import (
    ClutchMapParams,
    clutch_capacity_nm,
    clutch_torque_kernel,
)
from firmware_sim.values import IdentStatus

__all__ = [
    "IdentStatus",
    "IdentParams",
    "IdentResult",
    "IdentWindow",
    "select_samples",
    "check_excitation",
    "kisspoint_residuals_nm",
    "residual_rms_and_std_mm",
    "trust_region_kisspoint",
    "KissPointIdentifier",
]

FloatArray = NDArray[np.float64]


@with_ranges(
    {
        "lower_mm": (0.0, 50.0),
        "upper_mm": (0.0, 50.0),
        "x_cls_mm": (0.1, 50.0),
        "window_samples": (1, 100_000),
        "slot_samples": (1, 100_000),
        "max_iterations": (1, 1000),
        "initial_radius_mm": (1e-4, 50.0),
        "max_radius_mm": (1e-4, 50.0),
        "min_slip_rad_s": (0.0, 500.0),
        "xcls_margin_mm": (0.0, 10.0),
        "engaged_torque_nm": (0.0, 5000.0),
        "min_position_span_mm": (0.0, 50.0),
        "max_estimate_std_mm": (1e-6, 50.0),
    }
)
@dataclass(frozen=True)
class IdentParams:
    """Parameters of the kiss-point identification.

    lower_mm, upper_mm: the bounds [l_lo, l_up] of (17) [mm].
    x_cls_mm: x_cls of the model [mm]; None takes the clutch map's x_cls_mm.
    window_samples: length of the sliding window of slip-phase samples.
    slot_samples: new slip-phase samples that make a slot (one identification run).
    max_iterations: trust-region iterations (subproblems (19)) per run.
    initial_radius_mm: R_1 of Algorithm 1 step 7, at the start of every run [mm].
    max_radius_mm: cap on the radius [mm]; None = upper_mm - lower_mm.
    step_tol_mm: converged when the projected Gauss-Newton step is below this [mm].
    min_slip_rad_s: samples with slip below this (engine not faster than the clutch by at
        least this, e.g. a negative slip) are not launch slip phase and are rejected.
    xcls_margin_mm: samples with x > x_cls - margin are left out (steep part of (16a)) [mm].
    min_samples: minimum number of usable samples in the window.
    engaged_torque_nm: a sample "transmits torque" when its estimate exceeds this [Nm].
    min_engaged_samples: minimum number of samples that transmit torque.
    min_position_span_mm: minimum spread of the positions of those samples [mm].
    max_estimate_std_mm: largest acceptable Gauss-Newton standard deviation of the estimate
        (residual rms / sqrt(H)) [mm]; a larger one means too little excitation.
    """

    lower_mm: float = 3.0
    upper_mm: float = 6.0
    x_cls_mm: float | None = None
    window_samples: int = 150
    slot_samples: int = 25
    max_iterations: int = 8
    initial_radius_mm: float = 1.0
    max_radius_mm: float | None = None
    step_tol_mm: float = 1e-3
    min_slip_rad_s: float = 2.0
    xcls_margin_mm: float = 0.25
    min_samples: int = 20
    engaged_torque_nm: float = 15.0
    min_engaged_samples: int = 10
    min_position_span_mm: float = 0.3
    max_estimate_std_mm: float = 0.05

    def __post_init__(self) -> None:
        require_finite("lower_mm", self.lower_mm)
        require_finite("upper_mm", self.upper_mm)
        require_below("lower_mm", self.lower_mm, "upper_mm", self.upper_mm)
        require(self.lower_mm >= 0.0, "lower_mm", self.lower_mm, "be >= 0")
        if self.x_cls_mm is not None:
            require_positive("x_cls_mm", self.x_cls_mm)
        require_count("window_samples", self.window_samples, 1)
        require_count("slot_samples", self.slot_samples, 1)
        require_below(
            "slot_samples", self.slot_samples, "window_samples", self.window_samples, strict=False
        )
        require_count("max_iterations", self.max_iterations, 1)
        require_positive("initial_radius_mm", self.initial_radius_mm)
        if self.max_radius_mm is not None:
            require_positive("max_radius_mm", self.max_radius_mm)
        require_positive("step_tol_mm", self.step_tol_mm)
        require_non_negative("min_slip_rad_s", self.min_slip_rad_s)
        require_non_negative("xcls_margin_mm", self.xcls_margin_mm)
        require_count("min_samples", self.min_samples, 1)
        require_non_negative("engaged_torque_nm", self.engaged_torque_nm)
        require_count("min_engaged_samples", self.min_engaged_samples, 1)
        require_non_negative("min_position_span_mm", self.min_position_span_mm)
        require_positive("max_estimate_std_mm", self.max_estimate_std_mm)
        require_ranges(self, qualified=False)

    def x_cls(self, clutch: ClutchMapParams) -> float:
        """The x_cls used by the model [mm]."""
        return clutch.x_cls_mm if self.x_cls_mm is None else self.x_cls_mm

    def radius_cap(self) -> float:
        """The largest trust-region radius [mm]."""
        return self.upper_mm - self.lower_mm if self.max_radius_mm is None else self.max_radius_mm


@dataclass(frozen=True)
class IdentResult:
    """Outcome of one identification run.

    estimate_mm: the kiss-point estimate [mm] (the start when the status does not update it).
    status: see IdentStatus.
    iterations: subproblems (19) solved (trust-region iterations; LM: Jacobian evaluations).
    history_mm: the iterates c_0 (start), c_1, ... (a rejected step repeats the iterate) [mm].
    radius_history_mm: R_k used by each iteration k (empty for LM) [mm].
    step_history_mm: the trial steps s_k of (19), accepted or not (empty for LM) [mm].
    ratio_history: the ratios r_k of step 8.3 (empty for LM).
    residual_rms_nm: rms of the residuals r_i at the returned estimate [Nm].
    estimate_std_mm: Gauss-Newton standard deviation rms / sqrt(sum J_i^2) (inf if J = 0) [mm].
    n_samples: samples used after selection.
    n_function_evals, n_jacobian_evals: evaluations of the residuals and of J.
    at_bound: the estimate lies on l_lo or l_up.
    start_mm: the start (warm start) of the run [mm].
    message: a human-readable reason for the status.
    """

    estimate_mm: float
    status: IdentStatus
    iterations: int
    history_mm: tuple[float, ...]
    radius_history_mm: tuple[float, ...]
    step_history_mm: tuple[float, ...]
    ratio_history: tuple[float, ...]
    residual_rms_nm: float
    estimate_std_mm: float
    n_samples: int
    n_function_evals: int
    n_jacobian_evals: int
    at_bound: bool
    start_mm: float
    message: str = ""


@dataclass(frozen=True)
class IdentWindow:
    """The samples an identification run uses (after `select_samples`).

    capacity_nm: n R sat(mu - beta |w_i|) F per sample (the slip-dependent factor of (16a)).
    """

    x_mm: FloatArray
    slip_rad_s: FloatArray
    torque_hat_nm: FloatArray
    capacity_nm: FloatArray

    @property
    def n(self) -> int:
        return int(self.x_mm.size)


def select_samples(
    x_mm: ArrayLike,
    slip_rad_s: ArrayLike,
    torque_hat_nm: ArrayLike,
    params: IdentParams,
    clutch: ClutchMapParams,
) -> IdentWindow:
    """Keep the finite slip-phase samples below x_cls - xcls_margin_mm (see module docs)."""
    x = np.asarray(x_mm, dtype=np.float64).ravel()
    slip = np.asarray(slip_rad_s, dtype=np.float64).ravel()
    torque = np.asarray(torque_hat_nm, dtype=np.float64).ravel()
    if not (x.size == slip.size == torque.size):
        raise ValueError(
            "x_mm, slip_rad_s and torque_hat_nm must have the same length, got "
            f"{x.size}, {slip.size}, {torque.size}"
        )
    keep = np.isfinite(x) & np.isfinite(slip) & np.isfinite(torque)
    with np.errstate(invalid="ignore"):
        keep &= slip >= params.min_slip_rad_s
        keep &= (x >= 0.0) & (x <= params.x_cls(clutch) - params.xcls_margin_mm)
    return IdentWindow(x[keep], slip[keep], torque[keep], clutch_capacity_nm(slip[keep], clutch))


def check_excitation(window: IdentWindow, params: IdentParams) -> str | None:
    """None if the window has enough excitation for (17), else the reason."""
    if window.n < params.min_samples:
        return f"{window.n} usable samples < min_samples={params.min_samples}"
    engaged = window.torque_hat_nm > params.engaged_torque_nm
    n_engaged = int(np.count_nonzero(engaged))
    if n_engaged < params.min_engaged_samples:
        return (
            f"{n_engaged} samples above {params.engaged_torque_nm} Nm < "
            f"min_engaged_samples={params.min_engaged_samples}"
        )
    span = float(np.ptp(window.x_mm[engaged]))
    if span < params.min_position_span_mm:
        return (
            f"position span {span:.3f} mm of the torque-transmitting samples < "
            f"min_position_span_mm={params.min_position_span_mm}"
        )
    return None


def kisspoint_residuals_nm(
    kisspoint_mm: float, window: IdentWindow, clutch: ClutchMapParams, x_cls_mm: float
) -> tuple[FloatArray, FloatArray]:
    """Residuals r_i = T_a(x_i, c, w_i) - T_hat_i of (17) and their Jacobian J_i = dT_a/dc.

    The model is `clutch_map.clutch_torque_kernel`, the same code as `clutch_torque_nm`.
    """
    if not 0.0 <= kisspoint_mm < x_cls_mm:
        raise ValueError(f"kisspoint_mm must lie in [0, {x_cls_mm}), got {kisspoint_mm!r}")
    model, jac = clutch_torque_kernel(window.x_mm, kisspoint_mm, window.capacity_nm, x_cls_mm)
    return model - window.torque_hat_nm, jac


def residual_rms_and_std_mm(residual: FloatArray, jac: FloatArray) -> tuple[float, float]:
    """(residual rms [Nm], Gauss-Newton standard deviation of the estimate [mm]).

    The standard deviation is sigma / sqrt(sum J_i^2) with sigma^2 = sum r_i^2 / (n - 1)
    (inf if J = 0). Shared by the trust-region method and the LM baseline.
    """
    n = residual.size
    rms = float(math.sqrt(float(residual @ residual) / n)) if n else float("nan")
    h = float(jac @ jac)
    dof = max(n - 1, 1)
    sigma = math.sqrt(float(residual @ residual) / dof)
    return rms, (sigma / math.sqrt(h) if h > 0.0 else float("inf"))


def _validate_start(start_mm: float, params: IdentParams) -> float:
    require_finite("start_mm", start_mm)
    return min(max(float(start_mm), params.lower_mm), params.upper_mm)


@dataclass
class _Trace:
    """What one run records: iterates, radii, trial steps, ratios and evaluation counts."""

    history: list[float]
    radii: list[float] = field(default_factory=list)
    steps: list[float] = field(default_factory=list)
    ratios: list[float] = field(default_factory=list)
    nfev: int = 0
    njev: int = 0

    @property
    def iterations(self) -> int:
        return len(self.steps)

    def record(self, radius: float, step: float, ratio: float) -> None:
        self.radii.append(radius)
        self.steps.append(step)
        self.ratios.append(ratio)


@dataclass(frozen=True)
class _Fit:
    """The fixed data of one run: the window, the model and the bounds [lo, up] of (17)."""

    window: IdentWindow
    clutch: ClutchMapParams
    x_cls: float
    lo: float
    up: float
    start: float

    def residuals(self, c: float) -> tuple[FloatArray, FloatArray]:
        return kisspoint_residuals_nm(c, self.window, self.clutch, self.x_cls)

    def result(self, c: float, status: IdentStatus, trace: _Trace, message: str) -> IdentResult:
        if self.window.n:
            rms, std = residual_rms_and_std_mm(*self.residuals(c))
        else:
            rms, std = float("nan"), float("inf")
        return IdentResult(
            estimate_mm=c,
            status=status,
            iterations=trace.iterations,
            history_mm=tuple(trace.history),
            radius_history_mm=tuple(trace.radii),
            step_history_mm=tuple(trace.steps),
            ratio_history=tuple(trace.ratios),
            residual_rms_nm=rms,
            estimate_std_mm=std,
            n_samples=self.window.n,
            n_function_evals=trace.nfev,
            n_jacobian_evals=trace.njev,
            at_bound=c <= self.lo or c >= self.up,
            start_mm=self.start,
            message=message,
        )


def trust_region_kisspoint(
    x_mm: ArrayLike,
    slip_rad_s: ArrayLike,
    torque_hat_nm: ArrayLike,
    start_mm: float,
    params: IdentParams | None = None,
    clutch: ClutchMapParams | None = None,
) -> IdentResult:
    """One run of the interior trust-region identification (17)-(20), see module docs.

    start_mm is projected onto [lower_mm, upper_mm]. Pure: no state is kept between calls.
    """
    params = IdentParams() if params is None else params
    clutch = ClutchMapParams() if clutch is None else clutch
    x_cls = params.x_cls(clutch)
    require_below("upper_mm", params.upper_mm, "x_cls", x_cls)
    start = _validate_start(start_mm, params)
    window = select_samples(x_mm, slip_rad_s, torque_hat_nm, params, clutch)
    fit = _Fit(window, clutch, x_cls, params.lower_mm, params.upper_mm, start)
    if window.n == 0:
        return fit.result(start, IdentStatus.NO_DATA, _Trace([start]), "no usable samples")
    reason = check_excitation(window, params)
    if reason is not None:
        return fit.result(start, IdentStatus.INSUFFICIENT_EXCITATION, _Trace([start]), reason)
    c, status, message, trace = _iterate(fit, params)
    result = fit.result(c, status, trace, message)
    if result.estimate_std_mm > params.max_estimate_std_mm:
        message = (
            f"estimate std {result.estimate_std_mm:.3g} mm > max_estimate_std_mm="
            f"{params.max_estimate_std_mm} (found {c:.4f} mm, kept the start)"
        )
        return fit.result(start, IdentStatus.INSUFFICIENT_EXCITATION, trace, message)
    return result


def _converged(g: float, h: float, r: FloatArray, c: float, fit: _Fit, tol: float) -> str:
    """Convergence test ("while not converged"): the reason, or "" to go on."""
    if h > 0.0:
        s_gn = min(max(-g / h, fit.lo - c), fit.up - c)  # the projected Gauss-Newton step
        return "projected Gauss-Newton step below tol" if abs(s_gn) <= tol else ""
    if float(np.sum(r)) >= 0.0:
        # J = 0 for every sample (so g = H = 0) and the model does not transmit too little
        # torque: no descent direction (excluded by the excitation check in practice).
        return "zero gradient, no descent direction"
    return ""


def _ratio(actual: float, predicted: float, probe: bool) -> float:
    """r_k of step 8.3 for an actual and a predicted decrease of f."""
    if probe or predicted <= 0.0:
        # The model predicted no change. Getting a decrease, or no change either (the
        # trial is still in the flat region: look further), is at least as good as
        # predicted (r_k = 1, the radius grows); an increase is not (r_k = 0).
        return 1.0 if actual >= 0.0 else 0.0
    return actual / predicted


def _new_radius(radius: float, step: float, ratio: float, cap: float) -> float:
    """Radius update, step 8.3."""
    if ratio < 0.25:
        return 0.5 * abs(step)
    if ratio > 0.75 and abs(step) >= 0.99 * radius:
        return min(2.0 * radius, cap)
    return radius


def _iterate(fit: _Fit, params: IdentParams) -> tuple[float, IdentStatus, str, _Trace]:
    """Algorithm 1's iterations from fit.start: (estimate, status, message, trace)."""
    lo, up = fit.lo, fit.up
    radius_cap = params.radius_cap()
    radius = min(params.initial_radius_mm, radius_cap)
    c = fit.start
    r, j = fit.residuals(c)
    f = 0.5 * float(r @ r)
    trace = _Trace([c], nfev=1, njev=1)
    while True:
        g = float(r @ j)
        h = float(j @ j)
        reason = _converged(g, h, r, c, fit, params.step_tol_mm)
        if reason:
            return c, IdentStatus.CONVERGED, reason, trace
        if trace.iterations >= params.max_iterations:
            message = f"not converged in {params.max_iterations} iterations"
            return c, IdentStatus.MAX_ITERATIONS, message, trace
        # Subproblem (19) on [a, b] = [-R, R] intersected with the bounds.
        a, b = max(-radius, lo - c), min(radius, up - c)
        # Zero gradient (J = 0): probe towards lower kiss-points, since the model transmits
        # too little torque (sum r < 0, tested above).
        s, probe = (min(max(-g / h, a), b), False) if h > 0.0 else (a, True)
        if s == 0.0:
            # Only a probe at l_lo gets here: the data want a kiss-point below the bound.
            return c, IdentStatus.CONVERGED, "at the lower bound, zero gradient", trace
        psi = g * s + 0.5 * h * s * s
        c_trial = min(max(c + s, lo), up)  # c + (up - c) may round 1 ulp past the bound
        r_trial, j_trial = fit.residuals(c_trial)
        trace.nfev += 1
        trace.njev += 1
        f_trial = 0.5 * float(r_trial @ r_trial)
        ratio = _ratio(f - f_trial, -psi, probe)
        trace.record(radius, s, ratio)
        accepted = f_trial < f and lo <= c_trial <= up  # acceptance rule (20)
        if accepted:
            c, r, j, f = c_trial, r_trial, j_trial, f_trial
        trace.history.append(c)
        radius = _new_radius(radius, s, ratio, radius_cap)
        if accepted and abs(s) <= params.step_tol_mm:
            return c, IdentStatus.CONVERGED, "accepted step below tol", trace


class KissPointIdentifier:
    """Algorithm 1: sliding window of slip-phase samples, one trust-region run per slot.

    add_sample() keeps the usable slip-phase samples (finite, slip >= min_slip_rad_s) in a
    window of window_samples; every slot_samples new usable samples it runs
    `trust_region_kisspoint` on the window, warm-started from the last accepted estimate, and
    returns the IdentResult (None otherwise). A run whose status is CONVERGED or MAX_ITERATIONS
    updates the estimate; INSUFFICIENT_EXCITATION / NO_DATA keep it (and say so in the result).
    """

    def __init__(
        self,
        params: IdentParams | None = None,
        clutch: ClutchMapParams | None = None,
        initial_mm: float | None = None,
    ) -> None:
        self.params = IdentParams() if params is None else params
        self.clutch = ClutchMapParams() if clutch is None else clutch
        x_cls = self.params.x_cls(self.clutch)
        require_below("upper_mm", self.params.upper_mm, "x_cls", x_cls)
        if initial_mm is None:
            initial_mm = 0.5 * (self.params.lower_mm + self.params.upper_mm)
        self._estimate = _validate_start(initial_mm, self.params)
        n = self.params.window_samples
        self._x: deque[float] = deque(maxlen=n)
        self._slip: deque[float] = deque(maxlen=n)
        self._torque: deque[float] = deque(maxlen=n)
        self._since_run = 0
        self.rejected_samples = 0
        self.last_result: IdentResult | None = None

    @property
    def estimate_mm(self) -> float:
        """The last accepted kiss-point estimate [mm]."""
        return self._estimate

    @property
    def window_size(self) -> int:
        """Samples currently in the sliding window."""
        return len(self._x)

    def reset_window(self) -> None:
        """Start a new engagement: empty the window, keep the estimate."""
        self._x.clear()
        self._slip.clear()
        self._torque.clear()
        self._since_run = 0

    def add_sample(
        self, x_mm: float, slip_rad_s: float, torque_hat_nm: float
    ) -> IdentResult | None:
        """Add one sample; returns the run's result when this sample completes a slot."""
        usable = (
            is_finite_number(x_mm)
            and is_finite_number(slip_rad_s)
            and is_finite_number(torque_hat_nm)
            and slip_rad_s >= self.params.min_slip_rad_s
        )
        if not usable:
            self.rejected_samples += 1
            return None
        x, slip, torque = float(x_mm), float(slip_rad_s), float(torque_hat_nm)
        self._x.append(x)
        self._slip.append(slip)
        self._torque.append(torque)
        self._since_run += 1
        if self._since_run < self.params.slot_samples:
            return None
        self._since_run = 0
        result = trust_region_kisspoint(
            np.fromiter(self._x, float, len(self._x)),
            np.fromiter(self._slip, float, len(self._slip)),
            np.fromiter(self._torque, float, len(self._torque)),
            self._estimate,
            self.params,
            self.clutch,
        )
        if result.status.updates_estimate:
            self._estimate = result.estimate_mm
        self.last_result = result
        return result
