"""Stops: where the car stands before a launch request, and what the clutch did there
(metrics.json ``stops``), and the drag onset a drag reaction is measured from.

A stop is a maximal run of steps at which the driver model stands (HIL_TruthVehicle.DriverPhase
WAIT, from the run's start to the first launch, or STANDSTILL, entered once the braked car is
held after a launch) and no launch is requested; it ends at the step of the next launch request
(``end_s``, that step excluded) or at the end of the run. Without DriverPhase (a log of a
protocol before 1.6) a stop is a run without launch request from its first step at which the
true wheel speed is below ``REST_RAD_S`` (the run's first stop from step 0).

Per stop, on the plant's truth (HIL_Truth, HIL_TruthEngine, HIL_TruthVehicle) and the TCU's
state (TCU_ClutchCmd.TcuState; the truth at step k is attributed to the state the TCU sent at
step k-1, the command in force over the step that ends at k):

- ``standstill_clutch_torque_max_nm``: the largest |true clutch torque| outside LEARNING;
- ``standstill_learning_clutch_torque_max_nm``: the same while LEARNING (NaN: no learning);
- ``standstill_breakaway``: from the first step with WheelHeld, the true wheel speed exceeded
  ``BREAKAWAY_RAD_S`` or the true position moved more than ``BREAKAWAY_MM`` (None: unknown);
- ``wheel_speed_max_rad_s``, ``position_change_mm``: the largest of each from that step;
- ``min_engine_speed_rad_s``: the lowest true engine speed (HIL_TruthEngine, per step);
- ``learning_s``, ``learning_durations_s``: the time in LEARNING, in total and per learning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_sim.values import TcuState
from hil.analysis.metrics import GRIP_TORQUE_NM
from hil.protocol.values import DriverPhase

LEARNING = int(TcuState.LEARNING)
WAIT, STANDSTILL = int(DriverPhase.WAIT), int(DriverPhase.STANDSTILL)
BREAKAWAY_RAD_S = 0.05
BREAKAWAY_MM = 1.0
REST_RAD_S = 1e-3
DRAG_TORQUE_NM = GRIP_TORQUE_NM
"""True clutch torque above this while standing outside learning is drag."""


@dataclass(frozen=True)
class StandstillSignals:
    """Per-step arrays on the plant's time base; None (or NaN entries) where not known."""

    dt_s: float
    t_s: np.ndarray
    launch_request: np.ndarray
    clutch_torque_nm: np.ndarray
    engine_speed_rad_s: np.ndarray
    wheel_speed_rad_s: np.ndarray | None = None
    tcu_state: np.ndarray | None = None
    driver_phase: np.ndarray | None = None
    wheel_held: np.ndarray | None = None
    position_m: np.ndarray | None = None

    def learning(self) -> np.ndarray:
        """Per step: the TCU's state in force over the step ending there was LEARNING."""
        if self.tcu_state is None:
            return np.zeros(len(self.t_s), dtype=bool)
        state = np.r_[self.tcu_state[:1], self.tcu_state[:-1]]
        return state == LEARNING


@dataclass(frozen=True)
class StopMetrics:
    """Figures of one stop (see the module docstring)."""

    index: int
    start_s: float
    end_s: float
    """The launch request that ends the stop, or the end of the run (the last step + dt)."""
    launch_index: int | None
    """The launch the stop comes before (None: the run ends standing)."""
    standstill_clutch_torque_max_nm: float
    standstill_learning_clutch_torque_max_nm: float
    standstill_breakaway: bool | None
    wheel_speed_max_rad_s: float
    position_change_mm: float
    min_engine_speed_rad_s: float
    learning_s: float
    learning_durations_s: list[float] = field(default_factory=list)


def stop_bounds(sig: StandstillSignals) -> list[tuple[int, int]]:
    """[k0, k1) of every stop (k1: the step of the launch request, or len(t))."""
    request = np.asarray(sig.launch_request) > 0.5
    n = len(sig.t_s)
    if sig.driver_phase is not None:
        phase = np.asarray(sig.driver_phase)
        standing = ((phase == WAIT) | (phase == STANDSTILL)) & ~request
    else:
        standing = ~request
    out = []
    k = 0
    while k < n:
        if not standing[k]:
            k += 1
            continue
        k1 = k
        while k1 < n and standing[k1]:
            k1 += 1
        k0 = k if sig.driver_phase is not None or k == 0 else _at_rest(sig, k, k1)
        if k0 is not None and k0 < k1:
            out.append((k0, k1))
        k = k1
    return out


def _at_rest(sig: StandstillSignals, k0: int, k1: int) -> int | None:
    if sig.wheel_speed_rad_s is None:
        return k0
    rest = np.flatnonzero(np.abs(sig.wheel_speed_rad_s[k0:k1]) < REST_RAD_S)
    return k0 + int(rest[0]) if rest.size else None


def _max(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.max(finite)) if finite.size else math.nan


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[a, b) of every run of True in `mask`."""
    m = np.r_[False, np.asarray(mask, dtype=bool), False].astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _breakaway(sig: StandstillSignals, k0: int, k1: int) -> tuple[bool | None, float, float]:
    """(broke away, max |wheel speed|, max |position change| in mm) from the first held step."""
    if sig.wheel_held is None:
        kh: int | None = k0
    else:
        held = np.flatnonzero(np.asarray(sig.wheel_held[k0:k1]) > 0.5)
        kh = k0 + int(held[0]) if held.size else None
    if kh is None:
        return None, math.nan, math.nan
    w = sig.wheel_speed_rad_s
    w_max = _max(np.abs(w[kh:k1])) if w is not None else math.nan
    pos = sig.position_m
    moved = _max(np.abs(pos[kh:k1] - pos[kh]) * 1e3) if pos is not None else math.nan
    if math.isnan(w_max) and math.isnan(moved):
        return None, w_max, moved
    broke = (w_max > BREAKAWAY_RAD_S) or (moved > BREAKAWAY_MM + 1e-6)
    return bool(broke), w_max, moved


def stop_metrics(sig: StandstillSignals) -> list[StopMetrics]:
    """The figures of every stop of a run."""
    request = np.asarray(sig.launch_request) > 0.5
    starts = np.flatnonzero(request & ~np.r_[False, request[:-1]])
    learning = sig.learning()
    torque = np.abs(np.asarray(sig.clutch_torque_nm, dtype=float))
    out = []
    for i, (k0, k1) in enumerate(stop_bounds(sig)):
        window = slice(k0, k1)
        learn = learning[window]
        broke, w_max, moved = _breakaway(sig, k0, k1)
        durations = [round((b - a) * sig.dt_s, 6) for a, b in _runs(learn)]
        end_s = float(sig.t_s[k1]) if k1 < len(sig.t_s) else float(sig.t_s[-1]) + sig.dt_s
        out.append(
            StopMetrics(
                index=i,
                start_s=float(sig.t_s[k0]),
                end_s=round(end_s, 6),
                launch_index=int(np.count_nonzero(starts < k1)) if k1 < len(sig.t_s) else None,
                standstill_clutch_torque_max_nm=_max(torque[window][~learn]),
                standstill_learning_clutch_torque_max_nm=_max(torque[window][learn]),
                standstill_breakaway=broke,
                wheel_speed_max_rad_s=w_max,
                position_change_mm=moved,
                min_engine_speed_rad_s=-_max(-np.asarray(sig.engine_speed_rad_s[window])),
                learning_s=round(float(np.count_nonzero(learn)) * sig.dt_s, 6),
                learning_durations_s=durations,
            )
        )
    return out


def drag_onset(sig: StandstillSignals, k_from: int, k_to: int) -> int | None:
    """The first step in [k_from, k_to] (both within one stop) with true clutch torque above
    ``DRAG_TORQUE_NM`` while standing outside LEARNING; None without one."""
    learning = sig.learning()
    for k0, k1 in stop_bounds(sig):
        a, b = max(k0, k_from), min(k1 - 1, k_to)
        if a > b:
            continue
        over = np.flatnonzero(
            (np.abs(sig.clutch_torque_nm[a : b + 1]) > DRAG_TORQUE_NM) & ~learning[a : b + 1]
        )
        if over.size:
            return a + int(over[0])
    return None
