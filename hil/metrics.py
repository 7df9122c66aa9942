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
- min position relative to the request (roll-back), when the position is known.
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
        slots = sig.ident_slots.between(t0, t_kiss)
        iters = sig.ident_iterations.between(t0, t_kiss)
        new_slot = np.diff(slots, prepend=sig.ident_slots.at(t0 - dt)) != 0 if len(slots) else slots
        est = sig.kiss_estimate.at(t_kiss)
        true = float(sig.kiss_true_mm[k_kiss])
        pos = sig.position_m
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
                min_position_m=(
                    float(np.min(pos[k0:k_end]) - pos[k0]) if pos is not None else math.nan
                ),
            )
        )
    return out
