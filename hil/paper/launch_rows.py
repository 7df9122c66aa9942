"""The rows of Figs. 5-6: the closed-loop launch measured on its decoded bus log against what
the paper's text states about it.

The paper's Fig. 5 plots the clutch-torque set-point T_fc, its estimate T_fc^b and the engine
torque T_eng; Fig. 6 the engine and clutch speeds and the set-point w_clutch^ref. The text
gives no number read off either figure; the numbers it does give for these signals are the
MPC's constraints (10)-(14) of section 3.1, and it describes the engaged phase ("the throwout
bearing position reaches its maximum value, corresponding the maximum torque transmittable by
the clutch"). Those are the paper cells here; a quantity the paper gives no number for is
"not stated" (verdict "not stated": ours is shown, there is nothing to compare with).

`measure_launch` measures `LaunchQuantities` on a `hil.analysis.report.Trace`; `closed_loop_rows` makes
the rows (the four summary rows, then one per quantity).
"""

from __future__ import annotations

import math
from typing import Any, TypedDict

import numpy as np

from hil.analysis.report import Trace
from hil.paper.config import ReproduceConfig
from hil.paper.records import ClosedLoopResult, LaunchQuantities, TableRow

__all__ = ["PAPER_LIMITS", "closed_loop_rows", "measure_launch"]


class PaperLimits(TypedDict):
    """The constraints (10)-(14): (low, high) ranges and single bounds."""

    engine_torque_nm: tuple[float, float]
    clutch_torque_nm: tuple[float, float]
    engine_torque_step_nm: float
    engine_speed_rad_s: tuple[float, float]
    clutch_speed_min_rad_s: float


#: The numbers of section 3.1, as the paper prints them (not the firmware's parameters).
PAPER_LIMITS: PaperLimits = {
    "engine_torque_nm": (-73.0, 320.0),  # (10)
    "clutch_torque_nm": (0.0, 425.0),  # (11)
    "engine_torque_step_nm": 20.0,  # (12), "in one step"
    "engine_speed_rad_s": (60.0, 600.0),  # (13)
    "clutch_speed_min_rad_s": 0.0,  # (14)
}
SLIPPING, LOCKED = 1, 2  # HIL_Truth.ClutchState
SETPOINT_LSB_NM = 0.1  # TCU_ControlStatus.ClutchTorqueSetpoint resolution
NOISE_SIGMAS = 4.0  # a measured clutch speed within this many noise std of 0 counts as >= 0


def _on(trace: Trace, t: np.ndarray, message: str, signal: str) -> np.ndarray:
    """A signal sampled on the time base t (the last value at or before each instant)."""
    ts, values = trace.get(message, signal)
    if not len(values):
        return np.full(t.shape, math.nan)
    idx = np.clip(np.searchsorted(ts, t + 1e-9, side="right") - 1, 0, None)
    return values[idx]


def _range(values: np.ndarray) -> tuple[float | None, float | None]:
    values = values[np.isfinite(values)]
    return (float(np.min(values)), float(np.max(values))) if len(values) else (None, None)


def _rms_max(values: np.ndarray) -> tuple[float | None, float | None]:
    values = np.abs(values[np.isfinite(values)])
    if not len(values):
        return None, None
    return float(math.sqrt(float(np.mean(values**2)))), float(np.max(values))


def _request_steps(trace: Trace) -> tuple[float | None, int, int]:
    """(max |change|, changes above (12), changes) of TorqueRequest while a request is active."""
    _, request = trace.get("TCU_EngineTorqueReq", "TorqueRequest")
    _, mode = trace.get("TCU_EngineTorqueReq", "RequestMode")
    if len(request) < 2:
        return None, 0, 0
    active = (mode[1:] != 0) & (mode[:-1] != 0)
    steps = np.abs(np.diff(request))[active]
    limit = PAPER_LIMITS["engine_torque_step_nm"] + 1e-6
    return (float(np.max(steps)) if len(steps) else None), int(np.sum(steps > limit)), len(steps)


def measure_launch(
    trace: Trace, x_cls_mm: float, clutch_speed_noise_rad_s: float
) -> LaunchQuantities:
    """The quantities of Figs. 5-6 on the time base of HIL_Truth (one frame per step)."""
    t = trace.get("HIL_Truth", "ClutchState")[0]
    state = _on(trace, t, "HIL_Truth", "ClutchState")
    request = _on(trace, t, "DRIVER_Input", "LaunchRequest") > 0.5
    rising = np.flatnonzero(request & ~np.concatenate(([False], request[:-1])))
    request_time = float(t[rising[0]]) if len(rising) else None
    launched = t >= (request_time if request_time is not None else math.inf)
    slipping = launched & (state == SLIPPING)
    locked_at = np.flatnonzero(launched & (state == LOCKED))
    after = np.zeros(t.shape, bool)
    if len(locked_at):
        after[locked_at[0] :] = True
    lockup = float(t[locked_at[0]]) if len(locked_at) else None
    engine_torque = trace.get("ECU_EngineStatus", "EngineTorqueActual")[1]
    setpoint = _on(trace, t, "TCU_ControlStatus", "ClutchTorqueSetpoint")
    full_after = throwout = None
    # the largest transmittable torque: (11)'s bound at the friction the TCU has identified
    # (TCU_LearnStatus.FrictionScale; 1 in a log without it)
    scale = _on(trace, t, "TCU_LearnStatus", "FrictionScale")
    scale = np.where(np.isfinite(scale), scale, 1.0)
    capacity = PAPER_LIMITS["clutch_torque_nm"][1] * np.minimum(scale, 1.0)
    full = np.flatnonzero(after & (setpoint >= capacity - SETPOINT_LSB_NM / 2))
    if lockup is not None and len(full):
        full_after = float(t[full[0]]) - lockup
        position = _on(trace, t, "PLANT_Driveline", "ThrowoutPosMeas")[full[0] :]
        throwout = float(np.median(position))
    estimate_error = _on(trace, t, "TCU_ControlStatus", "ClutchTorqueEstimate") - _on(
        trace, t, "HIL_Truth", "TrueClutchTorque"
    )
    clutch_speed = _on(trace, t, "PLANT_Driveline", "ClutchSpeed")
    ref_error = clutch_speed - _on(trace, t, "TCU_ControlStatus", "ClutchSpeedRef")
    slip_after = np.abs(_on(trace, t, "HIL_Truth", "SlipSpeed")[after])
    step_max, over, n_steps = _request_steps(trace)
    return LaunchQuantities(
        *_range(engine_torque),
        request_step_max_nm=step_max,
        request_steps_over_limit=over,
        request_steps=n_steps,
        engine_torque_step_max_nm=(
            float(np.max(np.abs(np.diff(engine_torque)))) if len(engine_torque) > 1 else None
        ),
        setpoint_min_nm=_range(setpoint)[0],
        setpoint_max_nm=_range(setpoint)[1],
        request_time_s=request_time,
        lockup_time_s=lockup,
        setpoint_full_after_s=full_after,
        throwout_after_full_mm=throwout,
        x_cls_mm=float(x_cls_mm),
        estimate_rms_nm=_rms_max(estimate_error[slipping])[0],
        estimate_max_nm=_rms_max(estimate_error[slipping])[1],
        slip_samples=int(np.sum(slipping)),
        engine_speed_min_rad_s=_range(trace.get("ECU_EngineStatus", "EngineSpeed")[1])[0],
        engine_speed_max_rad_s=_range(trace.get("ECU_EngineStatus", "EngineSpeed")[1])[1],
        clutch_speed_min_rad_s=_range(clutch_speed)[0],
        clutch_speed_noise_rad_s=float(clutch_speed_noise_rad_s),
        speed_ref_rms_rad_s=_rms_max(ref_error[slipping])[0],
        speed_ref_max_rad_s=_rms_max(ref_error[slipping])[1],
        slip_max_after_lockup_rad_s=float(np.max(slip_after)) if len(slip_after) else None,
        stays_locked=bool(np.all(state[after] == LOCKED)) if lockup is not None else None,
    )


def _n(value: float | None, fmt: str = ".1f") -> str:
    return "n/a" if value is None else format(value, fmt)


def _within(value: float | None, low: float, high: float) -> bool:
    return value is not None and low <= value <= high


def _engine_torque_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    low, high = PAPER_LIMITS["engine_torque_nm"]
    ok = _within(q.engine_torque_min_nm, low, high) and _within(q.engine_torque_max_nm, low, high)
    measured = f"EngineTorqueActual {_n(q.engine_torque_min_nm)} .. {_n(q.engine_torque_max_nm)} Nm"
    if ok:
        return measured, "agrees", f"inside [{low:g}, {high:g}] Nm"
    return measured, "differs", f"outside [{low:g}, {high:g}] Nm"


def _torque_step_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    limit = PAPER_LIMITS["engine_torque_step_nm"]
    measured = (
        f"TorqueRequest while a request is active: max change {_n(q.request_step_max_nm)} Nm per "
        f"step, {q.request_steps_over_limit} of {q.request_steps} changes above {limit:g} Nm; "
        f"EngineTorqueActual: max change {_n(q.engine_torque_step_max_nm)} Nm per step"
    )
    if q.request_step_max_nm is None:
        return measured, "differs", "no torque request was active"
    if q.request_steps_over_limit == 0:
        return measured, "agrees", f"every change of what the TCU sends is within +-{limit:g} Nm"
    return (
        measured,
        "differs",
        f"{q.request_steps_over_limit} of {q.request_steps} changes of what the TCU sends exceed "
        f"+-{limit:g} Nm",
    )


def _setpoint_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    low, high = PAPER_LIMITS["clutch_torque_nm"]
    ok = _within(q.setpoint_min_nm, low, high) and _within(q.setpoint_max_nm, low, high)
    measured = f"ClutchTorqueSetpoint {_n(q.setpoint_min_nm)} .. {_n(q.setpoint_max_nm)} Nm"
    if ok:
        return measured, "agrees", f"inside [{low:g}, {high:g}] Nm"
    return measured, "differs", f"outside [{low:g}, {high:g}] Nm"


def _engaged_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    high = PAPER_LIMITS["clutch_torque_nm"][1]
    measured = (
        f"set-point at {high:g} Nm (x the identified friction scale, if below 1) "
        f"{_n(q.setpoint_full_after_s, '.2f')} s after lock-up; "
        f"measured throwout position from then on (median) {_n(q.throwout_after_full_mm, '.2f')}"
        f" mm, x_cls {q.x_cls_mm:g} mm"
    )
    if q.setpoint_full_after_s is None:
        return measured, "differs", f"the set-point never reaches {high:g} Nm after lock-up"
    if q.throwout_after_full_mm is None or q.throwout_after_full_mm < q.x_cls_mm:
        return measured, "differs", "the throwout bearing stays below x_cls (clutch not closed)"
    return (
        measured,
        "agrees",
        f"set-point at T_fc^max = {high:g} Nm and the bearing beyond x_cls (cushion spring fully "
        "compressed: the largest transmittable torque)",
    )


def _estimate_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    measured = (
        f"|ClutchTorqueEstimate - true clutch torque| over {q.slip_samples} slip samples: RMS "
        f"{_n(q.estimate_rms_nm, '.2f')} Nm, max {_n(q.estimate_max_nm, '.2f')} Nm"
    )
    return measured, "not stated", "the paper plots the estimate but gives no error"


def _engagement_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    measured = (
        f"launch request (t = {_n(q.request_time_s, '.2f')} s) to lock-up (t = "
        f"{_n(q.lockup_time_s, '.2f')} s): {_n(q.engagement_time_s, '.2f')} s"
    )
    return measured, "not stated", "the paper gives no engagement or lock-up time"


def _engine_speed_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    low, high = PAPER_LIMITS["engine_speed_rad_s"]
    ok = _within(q.engine_speed_min_rad_s, low, high) and _within(
        q.engine_speed_max_rad_s, low, high
    )
    measured = f"EngineSpeed {_n(q.engine_speed_min_rad_s)} .. {_n(q.engine_speed_max_rad_s)} rad/s"
    if ok:
        return measured, "agrees", f"inside [{low:g}, {high:g}] rad/s"
    return measured, "differs", f"outside [{low:g}, {high:g}] rad/s"


def _clutch_speed_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    floor = -NOISE_SIGMAS * q.clutch_speed_noise_rad_s
    measured = (
        f"lowest measured ClutchSpeed {_n(q.clutch_speed_min_rad_s, '.2f')} rad/s (sensor noise "
        f"std {q.clutch_speed_noise_rad_s:g} rad/s)"
    )
    if q.clutch_speed_min_rad_s is not None and q.clutch_speed_min_rad_s >= floor:
        return (
            measured,
            "agrees",
            f">= 0 within {NOISE_SIGMAS:g} noise std ({floor:g} rad/s): the clutch does not turn "
            "backwards",
        )
    return measured, "differs", f"below {floor:g} rad/s: more than sensor noise"


def _speed_ref_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    measured = (
        f"|ClutchSpeed - ClutchSpeedRef| over {q.slip_samples} slip samples: RMS "
        f"{_n(q.speed_ref_rms_rad_s, '.2f')} rad/s, max {_n(q.speed_ref_max_rad_s, '.2f')} rad/s"
    )
    return measured, "not stated", 'the paper shows the tracking ("good results"), no number'


def _locked_cells(q: LaunchQuantities) -> tuple[str, str, str]:
    measured = (
        f"true slip after lock-up: max {_n(q.slip_max_after_lockup_rad_s, '.2f')} rad/s; "
        f"locked at every sample from lock-up to the end: {q.stays_locked}"
    )
    if q.stays_locked and q.slip_max_after_lockup_rad_s == 0.0:
        return measured, "agrees", "engine and clutch turn together once locked"
    return measured, "differs", "the clutch slips again after lock-up"


#: (item, what the paper states, cells of ours) per quantity of Figs. 5-6.
QUANTITY_ITEMS: tuple[tuple[str, str, Any], ...] = (
    ("Fig. 5: engine torque T_eng", "T_e in [-73, 320] Nm (10)", _engine_torque_cells),
    (
        "Fig. 5: engine torque change per step",
        "at most 20 Nm up or down in one 10 ms step (12)",
        _torque_step_cells,
    ),
    ("Fig. 5: clutch-torque set-point T_fc", "T_fc in [0, 425] Nm (11)", _setpoint_cells),
    (
        "Fig. 5: engaged phase",
        "throwout bearing at its maximum, the maximum torque transmittable by the clutch",
        _engaged_cells,
    ),
    (
        "Fig. 5: clutch-torque estimate T_fc^b",
        "shown during the slipping phase; its error: not stated",
        _estimate_cells,
    ),
    (
        "Figs. 5-6: engagement time",
        "launch to lock-up (the end of the slipping phase in both figures): not stated",
        _engagement_cells,
    ),
    ("Fig. 6: engine speed w_e", "w_e in [60, 600] rad/s (13)", _engine_speed_cells),
    ("Fig. 6: clutch speed w_c", "w_c >= 0 rad/s (14)", _clutch_speed_cells),
    (
        "Fig. 6: clutch speed vs set-point w_clutch^ref",
        '"good results" for the MPC; the tracking error: not stated',
        _speed_ref_cells,
    ),
    (
        "Fig. 6: speeds after lock-up",
        "locked up: clutch disc at the flywheel's speed (section 2)",
        _locked_cells,
    ),
)


_CLOSED_LOOP_ITEMS = (
    (
        "Figs. 5-6: lock-up and engagement time",
        "comfortable lock-up, reasonable engagement time (time: not stated)",
    ),
    ("Figs. 5-6: engine stall", "no stall: w_e >= w_e^kill = 60 rad/s (13)"),
    ("Figs. 5-6: kiss-point in the loop", "identification robust enough to update x_cnt"),
    (
        "Figs. 5-6: plotted signals",
        "T_fc set-point, T_fc estimate, T_eng; w_engine, w_clutch, w_clutch^ref",
    ),
)


def closed_loop_rows(closed: ClosedLoopResult, config: ReproduceConfig) -> list[TableRow]:
    """The rows of Figs. 5-6: four summary rows from the run's metrics, then one per quantity
    of `QUANTITY_ITEMS` (or, for every row, why there is no number)."""
    items = _CLOSED_LOOP_ITEMS + tuple((item, paper) for item, paper, _ in QUANTITY_ITEMS)
    if closed.status != "ok" or closed.metrics is None or closed.quantities is None:
        verdict = "not run" if closed.status == "skipped" else "differs"
        why = "" if closed.status == "skipped" else "the closed-loop run failed"
        return [
            TableRow(i, p, f"{closed.status}: {closed.message}", verdict, why) for i, p in items
        ]
    m, q = closed.metrics, closed.quantities
    return [
        TableRow(*items[0], *_lockup_cells(m)),
        TableRow(*items[1], *_stall_cells(m)),
        TableRow(*items[2], *_kisspoint_cells(m, closed, config)),
        TableRow(*items[3], *_signal_cells(closed)),
    ] + [TableRow(item, paper, *cells(q)) for item, paper, cells in QUANTITY_ITEMS]


def _lockup_cells(m: dict[str, Any]) -> tuple[str, str, str]:
    """measured, verdict, why of the lock-up row."""
    t_eng = m.get("engagement_time_s")
    locked = bool(m.get("lockup_reached"))
    measured = (
        f"lock-up reached: {locked}; engagement time "
        + ("n/a" if t_eng is None else f"{t_eng:.2f} s")
        + (
            ""
            if m.get("lockup_slip_accel_rad_s2") is None
            else f"; slip acceleration at lock-up {m['lockup_slip_accel_rad_s2']:.1f} rad/s^2"
        )
    )
    if locked:
        return (
            measured,
            "agrees",
            "lock-up reached; the paper gives no number for the time or the comfort",
        )
    return measured, "differs", "no lock-up"


def _stall_cells(m: dict[str, Any]) -> tuple[str, str, str]:
    """measured, verdict, why of the engine-stall row."""
    stalled = m.get("stalled")
    w_min = m.get("min_engine_speed_rad_s")
    ok = stalled is False and w_min is not None and w_min >= 60.0
    measured = f"stalled: {stalled}; min engine speed " + (
        "n/a" if w_min is None else f"{w_min:.1f} rad/s"
    )
    if ok:
        return measured, "agrees", "no stall, engine speed stayed >= 60 rad/s"
    return measured, "differs", "stall or engine speed below 60 rad/s"


def _kisspoint_cells(
    m: dict[str, Any], closed: ClosedLoopResult, config: ReproduceConfig
) -> tuple[str, str, str]:
    """measured, verdict, why of the kiss-point row."""
    err = m.get("kisspoint_error_mm")
    ok = err is not None and abs(err) <= config.tolerance_mm
    measured = (
        "estimate "
        + (
            "n/a"
            if m.get("kisspoint_estimate_mm") is None
            else f"{m['kisspoint_estimate_mm']:.3f} mm"
        )
        + ", true "
        + ("n/a" if m.get("kisspoint_true_mm") is None else f"{m['kisspoint_true_mm']:.3f} mm")
        + ", error "
        + ("n/a" if err is None else f"{err:+.3f} mm")
        + (
            ""
            if closed.kisspoint_initial_mm is None
            else f" (the TCU's first reported estimate: {closed.kisspoint_initial_mm:.3f} mm)"
        )
    )
    if ok:
        return measured, "agrees", f"|error| <= {config.tolerance_mm:g} mm"
    return measured, "differs", f"|error| > {config.tolerance_mm:g} mm or no estimate"


def _signal_cells(closed: ClosedLoopResult) -> tuple[str, str, str]:
    """measured, verdict, why of the plotted-signals row."""
    samples = closed.signal_samples or {}
    missing = [k for k, v in samples.items() if v == 0]
    measured = ", ".join(f"{k.split('.')[1]}: {v} samples" for k, v in samples.items())
    if not missing:
        return measured, "agrees", "every signal logged"
    return measured, "differs", "not logged: " + ", ".join(missing)
