"""metrics.json ``stops`` and the TCU's drag reactions, from a bus trace (`hil.analysis.standstill`'s
definitions), and the summaries a campaign bounds.

The true wheel speed is not on the bus: it is HIL_TruthEngine.TrueClutchSpeed over the total
ratio (the plant's first gear is always engaged and the driveline is rigid, w_c = r w_w). The
true bearing position is not on the bus either: a drag reaction's ``bearing_open_t_s`` is read
from the measured one (PLANT_Driveline.ThrowoutPosMeas, with the sensor's noise).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import numpy as np

from firmware_sim.timebase import STEP_S
from hil.analysis.standstill import (
    LEARNING,
    StandstillSignals,
    drag_onset,
    stop_bounds,
    stop_metrics,
)
from hil.analysis.trace import Trace

FAULT, DRAG = 5, 9  # TcuState.FAULT, FaultCode.DRAG (firmware_sim.values)
DRAG_REACTION = "drag: clutch opened, re-learn"


def run_constants(scenario: dict[str, Any] | None) -> tuple[float, float]:
    """(total ratio, clutch.open_threshold_mm) of a run's scenario.json, else the defaults
    (`hil.plant.params`, imported only then: a run folder's scenario.json has them)."""
    vehicle = (scenario or {}).get("vehicle") or {}
    clutch = (scenario or {}).get("clutch") or {}
    keys = ("gear_ratio", "final_drive_ratio")
    if any(k not in vehicle for k in keys) or "open_threshold_mm" not in clutch:
        from hil.plant.params import ClutchParams, VehicleParams

        default = VehicleParams()
        vehicle = {k: getattr(default, k) for k in keys} | vehicle
        clutch = {"open_threshold_mm": ClutchParams().open_threshold_mm} | clutch
    ratio = float(vehicle["gear_ratio"]) * float(vehicle["final_drive_ratio"])
    return ratio, float(clutch["open_threshold_mm"])


def per_step(trace: Trace, message: str, signal: str) -> np.ndarray | None:
    """A signal on HIL_Truth's steps: its value at each step it was logged, NaN at the others;
    None if the log has none of it."""
    t = trace.series["HIL_Truth"]["t_s"]
    ts, values = trace.get(message, signal)
    if not len(values):
        return None
    out = np.full(len(t), np.nan)
    idx = np.clip(np.searchsorted(t, ts - 1e-9), 0, len(t) - 1)
    ok = np.abs(t[idx] - ts) < 1e-6
    out[idx[ok]] = values[ok]
    return out


def standstill_signals(trace: Trace, ratio: float) -> StandstillSignals | None:
    """The stops' signals of a trace (None without HIL_Truth or DRIVER_Input)."""
    if not trace.has("HIL_Truth") or not trace.has("DRIVER_Input"):
        return None
    truth = trace.series["HIL_Truth"]
    t = truth["t_s"]
    nan = np.full(len(t), np.nan)
    request = per_step(trace, "DRIVER_Input", "LaunchRequest")
    assert request is not None  # a DRIVER_Input frame carries it (`DriverInput`)
    clutch_speed = per_step(trace, "HIL_TruthEngine", "TrueClutchSpeed")
    engine = per_step(trace, "HIL_TruthEngine", "TrueEngineSpeed")
    return StandstillSignals(
        dt_s=STEP_S,  # the protocol's step (a log with a foreign stream has equal times)
        t_s=t,
        launch_request=np.nan_to_num(request, nan=0.0),
        clutch_torque_nm=truth["TrueClutchTorque"],
        engine_speed_rad_s=engine if engine is not None else nan,
        wheel_speed_rad_s=clutch_speed / ratio if clutch_speed is not None else None,
        tcu_state=per_step(trace, "TCU_ClutchCmd", "TcuState"),
        driver_phase=per_step(trace, "HIL_TruthVehicle", "DriverPhase"),
        wheel_held=per_step(trace, "HIL_TruthVehicle", "WheelHeld"),
        position_m=per_step(trace, "HIL_TruthVehicle", "TruePosition"),
    )


def _cut(start_s: float, end_s: float, gaps: list[list[int]], step_s: float) -> str | None:
    k0, k1 = round(start_s / step_s), round(end_s / step_s)
    cut = [g for g in gaps if g[0] <= k1 and g[1] >= k0]
    return ", ".join(f"{a}-{b}" for a, b in cut) if cut else None


def stop_figures(
    sig: StandstillSignals | None, gaps: list[list[int]]
) -> tuple[dict[str, Any], list[str]]:
    """metrics.json ``stops`` and the top-level standstill summaries (over the stops that no
    gap of the log cuts; a cut stop's figures are null, with the reason); the reasons."""
    stops = [asdict(s) for s in (stop_metrics(sig) if sig is not None else [])]
    withheld = []
    dt_s = sig.dt_s if sig is not None else 0.0  # (no signals: no stops)
    for stop in stops:
        cut = _cut(stop["start_s"], stop["end_s"], gaps, dt_s)
        if cut:
            reason = f"stop {stop['index']}: frames missing in steps {cut}"
            for key in stop:
                if key not in ("index", "start_s", "end_s", "launch_index"):
                    stop[key] = None
            stop["withheld"] = reason
            withheld.append(reason)
    whole = [s for s in stops if "withheld" not in s]

    def most(key: str, sign: float = 1.0) -> float | None:
        values = [sign * s[key] for s in whole if s[key] is not None and math.isfinite(s[key])]
        return sign * max(values) if values else None

    broke = [s["standstill_breakaway"] for s in whole if s["standstill_breakaway"] is not None]
    summary = {
        "standstill_clutch_torque_max_nm": most("standstill_clutch_torque_max_nm"),
        "standstill_learning_clutch_torque_max_nm": most(
            "standstill_learning_clutch_torque_max_nm"
        ),
        "standstill_breakaway": True if any(broke) else (None if withheld or not broke else False),
        "standstill_min_engine_speed_rad_s": most("min_engine_speed_rad_s", -1.0),
        "learning_duration_max_s": max(
            (d for s in whole for d in s["learning_durations_s"]), default=None
        ),
        "stops": stops,
    }
    return summary, withheld


def launch_summaries(launches: list[dict[str, Any]]) -> dict[str, Any]:
    """The first launch's first-grip figures, the largest |figure| over the launches, the
    largest roll-back and the largest |mass error| of the launches after the first."""

    def largest(key: str, among: list[dict[str, Any]] = launches) -> float | None:
        values = [abs(x[key]) for x in among if x.get(key) is not None]
        values = [v for v in values if math.isfinite(v)]
        return max(values) if values else None

    first = launches[0] if launches else {}
    return {
        "rollback_m": largest("rollback_m"),
        "mass_error_after_first_launch_max": largest("mass_error", launches[1:]),
        "kiss_error_at_first_grip_mm": first.get("kiss_error_at_first_grip_mm"),
        "friction_scale_error_at_first_grip": first.get("friction_scale_error_at_first_grip"),
        "friction_scale_error": first.get("friction_scale_error"),
        "kiss_error_at_first_grip_max_mm": largest("kiss_error_at_first_grip_mm"),
        "friction_scale_error_at_first_grip_max": largest("friction_scale_error_at_first_grip"),
        "friction_scale_error_max": largest("friction_scale_error"),
    }


def drag_reactions(
    trace: Trace, sig: StandstillSignals | None, open_threshold_mm: float
) -> list[dict[str, Any]]:
    """metrics.json ``reactions`` of the TCU's drag detection: every entry into FAULT with
    TCU_Diag.FaultCode DRAG, with the drag's onset (true clutch torque above 5 Nm while
    standing outside learning, since the stop's start, the last learning or the last drag
    reaction), the latency from it, when the bearing was open (measured position at or below
    ``open_threshold_mm``), when the TCU left FAULT and when it began to learn again."""
    state = per_step(trace, "TCU_ClutchCmd", "TcuState") if trace.has("HIL_Truth") else None
    code = per_step(trace, "TCU_Diag", "FaultCode") if state is not None else None
    if sig is None or state is None or code is None:
        return []
    t = sig.t_s
    bearing = per_step(trace, "PLANT_Driveline", "ThrowoutPosMeas")
    fault = state == FAULT
    entries = np.flatnonzero(fault & ~np.r_[False, fault[:-1]])
    out: list[dict[str, Any]] = []
    k_after = 0
    for k in entries.tolist():
        if code[k] != DRAG:
            continue
        k_from = max(k_after, _stop_start(sig, k))
        learned = np.flatnonzero(state[k_from:k] == LEARNING)
        k_from = k_from + int(learned[-1]) + 1 if learned.size else k_from
        onset = drag_onset(sig, k_from, k)
        t_k = float(t[k])
        t_open = (
            _first_t(t, k, bearing <= open_threshold_mm + 1e-9) if bearing is not None else None
        )
        out.append(
            {
                "node": "tcu",
                "t_s": round(t_k, 6),
                "message": None,
                "reaction": DRAG_REACTION,
                "recovered_t_s": _first_t(t, k, state != FAULT),
                "torque_over_5nm_t_s": round(float(t[onset]), 6) if onset is not None else None,
                "latency_s": round(t_k - float(t[onset]), 6) if onset is not None else None,
                "bearing_open_t_s": t_open,
                "bearing_open_after_s": round(t_open - t_k, 6) if t_open is not None else None,
                "relearn_t_s": _first_t(t, k, state == LEARNING),
            }
        )
        k_after = k + 1
    return out


def _stop_start(sig: StandstillSignals, k: int) -> int:
    for k0, k1 in stop_bounds(sig):
        if k0 <= k < k1:
            return k0
    return k


def _first_t(t: np.ndarray, k: int, mask: np.ndarray) -> float | None:
    hit = np.flatnonzero(mask[k:])
    return round(float(t[k + int(hit[0])]), 6) if hit.size else None
