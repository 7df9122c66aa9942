"""Launch figures, one definition for the bus-log report and the CAN-free closed loop.

`launch_metrics` takes the signals on the plant's 10 ms time base (`LaunchSignals`) and
measures every launch, from a rising edge of the driver's launch request to the next one:

- engagement time: request to the first sample with the clutch locked;
- slip acceleration at lock-up (the no-lurch measure: a lurch-free lock-up has the slip speed
  and its rate reach zero together): the slope of a least-squares line through the last
  ``SLIP_FIT_SAMPLES`` slip samples before lock-up;
- max jerk: the largest |d a / dt| over [request, lock-up + 1 s], with a the vehicle's mean
  acceleration over each 10 ms step;
- min engine speed over [request, lock-up + 0.5 s];
- clutch energy: sum of clutch torque x slip x dt from the request to lock-up;
- kiss-point estimate, truth and error at lock-up + 1 s (or the end of the launch);
- identification slots run and the most iterations of one slot in the launch;
- min position relative to the request, and the roll-back (``rollback_m``: how far the car
  went back, 0 if it never did), when the position is known;
- max engine speed over the launch (from its request to the next one or the end);
- the vehicle-mass estimate (TCU_VehicleStatus.MassEstimate and MassStd) at lock-up + 1 s (or
  the end of the launch), and its error against HIL_TruthVehicle.TrueMass (estimate / true - 1;
  NaN where the log has neither);
- the first grip: the first step after the request whose true clutch torque exceeds
  ``GRIP_TORQUE_NM`` (``first_grip_time_s``); the kiss point the TCU uses then (its last
  TCU_LearnStatus.KissPointUsed at or before that step) against the true kiss point then
  (``kiss_error_at_first_grip_mm``), and its friction scale (TCU_LearnStatus.FrictionScale)
  then, and relative to the true one (HIL_TruthVehicle.TrueFrictionScale: used / true - 1) then
  and at lock-up (``friction_scale_error_at_first_grip``, ``friction_scale_error``); NaN where
  the signals are not known (a log of a protocol before 1.6) or there is no grip (no lock-up).

Over a whole run: `estimate_error` (the clutch-torque estimate (16b) against the truth while the
clutch slips: RMS, max and the lag of the best cross-correlation) and `request_figures` (the
torque requests as sent: the largest step between active requests against (12), and the
requests outside (10)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LOCKED = 2  # clutch state: 0 open, 1 slipping, 2 locked (HIL_Truth.ClutchState, ClutchState)
SLIP_FIT_SAMPLES = 5
JERK_WINDOW_S = 1.0
SPEED_WINDOW_S = 0.5
KISS_AFTER_LOCKUP_S = 1.0
GRIP_TORQUE_NM = 5.0
"""A clutch that transmits more than this (true torque) grips: the first grip of a launch, and
drag when the car should stand (`hil.analysis.standstill`)."""


@dataclass(frozen=True)
class Series:
    """A signal with its own time stamps [s] (e.g. a 100 ms message, or another node's frames)."""

    t_s: np.ndarray
    values: np.ndarray

    def at(self, t: float) -> float:
        """The last value at or before `t` (NaN before the first)."""
        i = int(np.searchsorted(self.t_s, t + 1e-9, side="right")) - 1
        return float(self.values[i]) if i >= 0 and len(self.values) else math.nan

    def between(self, t0: float, t1: float) -> np.ndarray:
        return self.values[(self.t_s >= t0 - 1e-9) & (self.t_s <= t1 + 1e-9)]


@dataclass(frozen=True)
class LaunchSignals:
    """Per-step arrays on the plant's time base, and series on their own."""

    dt_s: float
    t_s: np.ndarray
    launch_request: np.ndarray
    clutch_state: np.ndarray
    slip_rad_s: np.ndarray
    vehicle_accel_m_s2: np.ndarray
    """Mean acceleration over the step that ends at each sample."""
    clutch_torque_nm: np.ndarray
    kiss_true_mm: np.ndarray
    engine_speed: Series
    kiss_estimate: Series
    ident_slots: Series
    ident_iterations: Series
    position_m: np.ndarray | None = None
    kiss_used: Series | None = None
    """The kiss point the TCU's clutch map uses (TCU_LearnStatus.KissPointUsed)."""
    friction_scale: Series | None = None
    """The TCU's friction scale (TCU_LearnStatus.FrictionScale)."""
    true_friction_scale: np.ndarray | None = None
    """Per step: the plant's (HIL_TruthVehicle.TrueFrictionScale)."""
    mass_estimate: Series | None = None
    """The TCU's vehicle-mass estimate (TCU_VehicleStatus.MassEstimate)."""
    mass_std: Series | None = None
    """Its standard deviation (TCU_VehicleStatus.MassStd)."""
    true_mass_kg: np.ndarray | None = None
    """Per step: the plant's (HIL_TruthVehicle.TrueMass)."""


@dataclass(frozen=True)
class LaunchMetrics:
    """Figures of one launch (see the module docstring for the definitions)."""

    index: int
    request_time_s: float
    lockup_time_s: float
    """NaN if the clutch never locked in this launch."""
    engagement_time_s: float
    min_engine_speed_rad_s: float
    slip_accel_at_lockup_rad_s2: float
    max_jerk_m_s3: float
    clutch_energy_j: float
    kisspoint_true_mm: float
    kisspoint_estimate_mm: float
    kisspoint_error_mm: float
    ident_slots: int
    ident_iterations_max: int
    min_position_m: float
    """NaN when the position is not known (the bus log has no true position)."""
    first_grip_time_s: float = math.nan
    kiss_error_at_first_grip_mm: float = math.nan
    friction_scale_at_first_grip: float = math.nan
    friction_scale_error_at_first_grip: float = math.nan
    friction_scale_error: float = math.nan
    """At lock-up."""
    rollback_m: float = math.nan
    max_engine_speed_rad_s: float = math.nan
    mass_estimate_kg: float = math.nan
    mass_std_kg: float = math.nan
    mass_error: float = math.nan
    """mass_estimate_kg / the true mass - 1."""

    @property
    def locked(self) -> bool:
        return math.isfinite(self.lockup_time_s)


def _edges(flags: np.ndarray) -> np.ndarray:
    f = np.asarray(flags) > 0.5
    return np.flatnonzero(f & ~np.r_[False, f[:-1]])


def launch_metrics(sig: LaunchSignals) -> list[LaunchMetrics]:
    dt, t, n = sig.dt_s, sig.t_s, len(sig.t_s)
    starts = _edges(sig.launch_request)
    jerk = np.diff(sig.vehicle_accel_m_s2) / dt  # jerk[k] between samples k and k+1
    out = []
    for i, k0 in enumerate(starts):
        k_end = int(starts[i + 1]) if i + 1 < len(starts) else n
        locked = np.flatnonzero(sig.clutch_state[k0:k_end] == LOCKED)
        if locked.size:
            k_lock = int(k0 + locked[0])
            t_lock = float(t[k_lock])
            fit = slice(max(k0, k_lock - SLIP_FIT_SAMPLES), k_lock)
            tt, ss = t[fit], sig.slip_rad_s[fit]
            slip_accel = float(np.polyfit(tt - tt[0], ss, 1)[0]) if len(tt) >= 2 else math.nan
        else:
            k_lock, t_lock, slip_accel = k_end - 1, math.nan, math.nan
        t0 = float(t[k0])
        t_ref = float(t[k_lock])
        k_jerk = min(k_lock + round(JERK_WINDOW_S / dt), k_end - 1)
        j = jerk[k0:k_jerk]
        t_kiss = min(t_ref + KISS_AFTER_LOCKUP_S, float(t[k_end - 1]))
        k_kiss = min(int(np.searchsorted(t, t_kiss - 1e-9)), n - 1)
        engine = sig.engine_speed.between(t0, min(t_ref + SPEED_WINDOW_S, float(t[k_end - 1])))
        engine_all = sig.engine_speed.between(t0, float(t[k_end - 1]))
        slots = sig.ident_slots.between(t0, t_kiss)
        iters = sig.ident_iterations.between(t0, t_kiss)
        new_slot = np.diff(slots, prepend=sig.ident_slots.at(t0 - dt)) != 0 if len(slots) else slots
        est = sig.kiss_estimate.at(t_kiss)
        true = float(sig.kiss_true_mm[k_kiss])
        pos = sig.position_m
        low = float(np.min(pos[k0:k_end]) - pos[k0]) if pos is not None else math.nan
        out.append(
            LaunchMetrics(
                index=i,
                request_time_s=t0,
                lockup_time_s=t_lock,
                engagement_time_s=t_lock - t0,
                min_engine_speed_rad_s=float(np.min(engine)) if len(engine) else math.nan,
                slip_accel_at_lockup_rad_s2=slip_accel,
                max_jerk_m_s3=float(np.max(np.abs(j))) if len(j) else 0.0,
                clutch_energy_j=float(
                    np.sum(sig.clutch_torque_nm[k0 : k_lock + 1] * sig.slip_rad_s[k0 : k_lock + 1])
                    * dt
                ),
                kisspoint_true_mm=true,
                kisspoint_estimate_mm=est,
                kisspoint_error_mm=est - true,
                ident_slots=int(np.count_nonzero(new_slot)),
                ident_iterations_max=int(np.max(iters[new_slot])) if np.any(new_slot) else 0,
                min_position_m=low,
                rollback_m=max(-low, 0.0) if math.isfinite(low) else math.nan,
                max_engine_speed_rad_s=float(np.max(engine_all)) if len(engine_all) else math.nan,
                **grip_figures(sig, int(k0), k_end, k_lock if locked.size else None),
                **mass_figures(sig, t_kiss, k_kiss),
            )
        )
    return out


def mass_figures(sig: LaunchSignals, t_s: float, k: int) -> dict[str, float]:
    """The mass estimate, its std and its error at time t_s (step k; see the module doc)."""
    est = sig.mass_estimate.at(t_s) if sig.mass_estimate is not None else math.nan
    std = sig.mass_std.at(t_s) if sig.mass_std is not None else math.nan
    true = float(sig.true_mass_kg[k]) if sig.true_mass_kg is not None else math.nan
    error = est / true - 1.0 if true > 0.0 else math.nan
    return {"mass_estimate_kg": est, "mass_std_kg": std, "mass_error": error}


def grip_figures(sig: LaunchSignals, k0: int, k_end: int, k_lock: int | None) -> dict[str, float]:
    """The first-grip figures of the launch requested at step `k0` (the next one at `k_end`;
    lock-up at step `k_lock` or None): see the module docstring."""
    nan = math.nan
    grips = np.flatnonzero(sig.clutch_torque_nm[k0 + 1 : k_end] > GRIP_TORQUE_NM)
    k_grip = k0 + 1 + int(grips[0]) if grips.size else None

    def used(series: Series | None, k: int | None) -> float:
        return series.at(float(sig.t_s[k])) if series is not None and k is not None else nan

    def truth(k: int | None) -> float:
        scale = sig.true_friction_scale
        value = float(scale[k]) if scale is not None and k is not None else nan
        return value if value > 0.0 else nan

    scale_at_grip = used(sig.friction_scale, k_grip)
    return {
        "first_grip_time_s": float(sig.t_s[k_grip]) if k_grip is not None else nan,
        "kiss_error_at_first_grip_mm": used(sig.kiss_used, k_grip) - float(sig.kiss_true_mm[k_grip])
        if k_grip is not None
        else nan,
        "friction_scale_at_first_grip": scale_at_grip,
        "friction_scale_error_at_first_grip": scale_at_grip / truth(k_grip) - 1.0,
        "friction_scale_error": used(sig.friction_scale, k_lock) / truth(k_lock) - 1.0,
    }


#: Lags searched for the estimate's delay (steps either side).
ESTIMATE_MAX_LAG_STEPS = 5
#: The torque request's limits (10) and (12), for what the TCU sends.
REQUEST_LIMITS_NM = (-73.0, 320.0)
REQUEST_STEP_MAX_NM = 20.0


@dataclass(frozen=True)
class EstimateError:
    """The clutch-torque estimate against the truth over the slipping samples.

    rms_nm, max_nm: of estimate - truth; lag_steps: the shift of the estimate (positive: behind
    the truth) at which its normalised cross-correlation with the truth peaks, searched over
    +- ESTIMATE_MAX_LAG_STEPS; samples: slipping samples compared.
    """

    rms_nm: float
    max_nm: float
    lag_steps: int
    samples: int


def estimate_error(
    estimate_nm: np.ndarray, truth_nm: np.ndarray, slipping: np.ndarray
) -> EstimateError | None:
    """Estimate vs truth on one time base (both per step), over the samples where slipping is
    true; None without such samples."""
    est = np.asarray(estimate_nm, dtype=float)
    true = np.asarray(truth_nm, dtype=float)
    mask = np.asarray(slipping, dtype=bool)
    if not (est.shape == true.shape == mask.shape):
        raise ValueError(
            f"estimate, truth and slipping must have one shape, got {est.shape}, {true.shape}, "
            f"{mask.shape}"
        )
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return None
    err = est[idx] - true[idx]
    lags = ESTIMATE_MAX_LAG_STEPS
    inner = idx[(idx >= lags) & (idx < est.size - lags)]
    lag = 0
    if inner.size > 2:
        t = true[inner] - np.mean(true[inner])
        best = -np.inf
        for shift in range(-lags, lags + 1):
            e = est[inner + shift] - np.mean(est[inner + shift])
            norm = math.sqrt(float(np.dot(e, e) * np.dot(t, t)))
            corr = float(np.dot(e, t)) / norm if norm > 0.0 else -np.inf
            if corr > best:
                best, lag = corr, shift
    return EstimateError(
        rms_nm=float(np.sqrt(np.mean(err**2))),
        max_nm=float(np.max(np.abs(err))),
        lag_steps=lag,
        samples=int(idx.size),
    )


@dataclass(frozen=True)
class RequestFigures:
    """The torque requests as sent, while a request is active (mode not NONE).

    step_max_nm: the largest change between two consecutive active requests; step_violations:
    how many such changes exceed REQUEST_STEP_MAX_NM (12); bound_violations: active requests
    outside REQUEST_LIMITS_NM (10); active: how many requests were active.
    """

    step_max_nm: float
    step_violations: int
    bound_violations: int
    active: int


def request_figures(request_nm: np.ndarray, mode: np.ndarray) -> RequestFigures:
    """The figures of a sequence of sent requests and their modes (0 = NONE)."""
    req = np.asarray(request_nm, dtype=float)
    active = np.asarray(mode) != 0
    both = active[1:] & active[:-1]
    steps = np.abs(np.diff(req))[both]
    lo, hi = REQUEST_LIMITS_NM
    tol = 1e-6  # decoded values are multiples of the signal's factor in floating point
    return RequestFigures(
        step_max_nm=float(np.max(steps)) if steps.size else 0.0,
        step_violations=int(np.count_nonzero(steps > REQUEST_STEP_MAX_NM + tol)),
        bound_violations=int(np.count_nonzero(active & ((req < lo - tol) | (req > hi + tol)))),
        active=int(np.count_nonzero(active)),
    )
