"""Run report from the bus log alone: `metrics.json` and the figures of the paper (Figs. 5, 6).

The log decoded on the step time base (`hil.analysis.trace`: every 10 ms message stamped with the step
of the plant's ``HIL_Tick``); the console lines are `hil.analysis.report_text`'s. `Trace`,
`load_trace`, `trace_differences` and `summary_lines` are re-exported here.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.timebase import STEP_S
from hil.analysis.audit import LogAudit
from hil.analysis.auth_verdicts import authentication_summary, read_verdicts
from hil.analysis.draw import FigureProcess
from hil.analysis.fault_reactions import fault_reactions, injected_gaps
from hil.analysis.figures import figure_specs, on_truth_base, write_figures
from hil.analysis.metrics import (
    LaunchSignals,
    Series,
    estimate_error,
    launch_metrics,
    request_figures,
)
from hil.analysis.phase import node_phases
from hil.analysis.report_stops import (
    drag_reactions,
    launch_summaries,
    run_constants,
    standstill_signals,
    stop_figures,
)
from hil.analysis.report_text import summary_lines
from hil.analysis.trace import TIMING_SIGNALS, Trace, load_trace, trace_differences
from hil.protocol import Protocol
from hil.protocol.values import ClutchState
from hil.runfolder.dbc import run_protocol

__all__ = [
    "TIMING_SIGNALS",
    "Trace",
    "compute_metrics",
    "launch_signals",
    "load_trace",
    "summary_lines",
    "trace_differences",
    "write_figures",
    "write_report",
]

SLIPPING = int(ClutchState.SLIPPING)


def launch_signals(trace: Trace) -> LaunchSignals | None:
    """The launch signals of a bus trace, on the time base of HIL_Truth (one frame per step)."""
    if not trace.has("HIL_Truth") or not trace.has("DRIVER_Input"):
        return None
    t = trace.series["HIL_Truth"]["t_s"]

    def series(message: str, signal: str) -> Series:
        ts, values = trace.get(message, signal)
        return Series(ts, values)

    def on_base(message: str, signal: str) -> np.ndarray:
        s = series(message, signal)
        idx = np.clip(np.searchsorted(s.t_s, t + 1e-9, side="right") - 1, 0, None)
        return s.values[idx] if len(s.values) else np.zeros_like(t)

    def learned(signal: str) -> Series | None:
        return series("TCU_LearnStatus", signal) if trace.has("TCU_LearnStatus") else None

    truth = trace.series["HIL_Truth"]
    vehicle = trace.has("HIL_TruthVehicle")
    mass = trace.has("TCU_VehicleStatus")
    true_mass = vehicle and "TrueMass" in trace.series["HIL_TruthVehicle"]
    return LaunchSignals(
        dt_s=STEP_S,
        t_s=t,
        launch_request=on_base("DRIVER_Input", "LaunchRequest"),
        clutch_state=truth["ClutchState"],
        slip_rad_s=truth["SlipSpeed"],
        vehicle_accel_m_s2=truth["VehicleAccel"],
        clutch_torque_nm=truth["TrueClutchTorque"],
        kiss_true_mm=truth["TrueKissPoint"],
        engine_speed=series("HIL_TruthEngine", "TrueEngineSpeed"),
        kiss_estimate=series("TCU_IdentStatus", "KissPointEstimate"),
        ident_slots=series("TCU_IdentStatus", "SlotCounter"),
        ident_iterations=series("TCU_IdentStatus", "Iterations"),
        kiss_used=learned("KissPointUsed"),
        friction_scale=learned("FrictionScale"),
        true_friction_scale=on_base("HIL_TruthVehicle", "TrueFrictionScale") if vehicle else None,
        position_m=on_base("HIL_TruthVehicle", "TruePosition") if vehicle else None,
        mass_estimate=series("TCU_VehicleStatus", "MassEstimate") if mass else None,
        mass_std=series("TCU_VehicleStatus", "MassStd") if mass else None,
        true_mass_kg=on_base("HIL_TruthVehicle", "TrueMass") if true_mass else None,
    )


def estimate_and_request_figures(trace: Trace) -> dict[str, Any]:
    """The clutch-torque estimate against the truth while slipping (`hil.analysis.metrics.estimate_error`)
    and the sent torque requests against (10) and (12) (`hil.analysis.metrics.request_figures`)."""
    out: dict[str, Any] = {
        "estimate_rms_nm": None,
        "estimate_max_nm": None,
        "estimate_lag_steps": None,
        "estimate_samples": 0,
    }
    if trace.has("HIL_Truth") and trace.has("TCU_ControlStatus"):
        truth = trace.series["HIL_Truth"]
        est = estimate_error(
            on_truth_base(trace, "TCU_ControlStatus", "ClutchTorqueEstimate"),
            truth["TrueClutchTorque"],
            truth["ClutchState"] == SLIPPING,
        )
        if est is not None:
            out.update(
                estimate_rms_nm=est.rms_nm,
                estimate_max_nm=est.max_nm,
                estimate_lag_steps=est.lag_steps,
                estimate_samples=est.samples,
            )
    _, req = trace.get("TCU_EngineTorqueReq", "TorqueRequest")
    _, mode = trace.get("TCU_EngineTorqueReq", "RequestMode")
    figures = request_figures(req, mode)
    out.update(
        torque_request_step_max_nm=figures.step_max_nm,
        torque_request_step_violations=figures.step_violations,
        torque_request_bound_violations=figures.bound_violations,
    )
    return out


def whole_run_jerk(signals: LaunchSignals | None) -> float | None:
    """The largest |jerk| from the first launch request to the end of the log (the launch's
    figure ends 1 s after its lock-up; this one also holds the engine's limits after it)."""
    if signals is None:
        return None
    starts = np.flatnonzero(np.asarray(signals.launch_request) > 0.5)
    if not starts.size:
        return None
    jerk = np.abs(np.diff(signals.vehicle_accel_m_s2[starts[0] :])) / signals.dt_s
    return float(np.max(jerk)) if len(jerk) else None


def vehicle_figures(trace: Trace, signals: LaunchSignals | None, gaps: bool) -> dict[str, Any]:
    """The true engine speed's maximum, the jerk over the whole run (null with gaps), the
    TCU's vehicle-mass estimate at the end of the log (TCU_VehicleStatus), the true mass
    (HIL_TruthVehicle.TrueMass) and the estimate's error (estimate / true - 1); null where the
    log has not got them (a protocol before 1.7)."""

    def last(message: str, signal: str) -> float | None:
        _, values = trace.get(message, signal)  # empty for a message or signal the log lacks
        return float(values[-1]) if len(values) else None

    est, true = last("TCU_VehicleStatus", "MassEstimate"), last("HIL_TruthVehicle", "TrueMass")
    _, w_e = trace.get("HIL_TruthEngine", "TrueEngineSpeed")
    return {
        "max_engine_speed_rad_s": float(np.max(w_e)) if len(w_e) else None,
        "max_jerk_run_m_s3": whole_run_jerk(signals) if not gaps else None,
        "mass_estimate_kg": est,
        "mass_std_kg": last("TCU_VehicleStatus", "MassStd"),
        "mass_true_kg": true,
        "mass_error": est / true - 1.0 if est is not None and true else None,
    }


def _withhold_cut_launches(
    launches: list[dict[str, Any]], gaps: list[list[int]], end_s: float
) -> list[str]:
    """Null the figures of every launch whose window a gap of the log cuts; return the reasons.

    A launch's window runs from the step before its request (without it the rising edge itself
    may be lost) to the next request or the end of the log.
    """
    reasons = []
    for i, launch in enumerate(launches):
        k0 = round(launch["request_time_s"] / STEP_S) - 1
        t1 = launches[i + 1]["request_time_s"] if i + 1 < len(launches) else end_s
        k1 = round(t1 / STEP_S)
        cut = [g for g in gaps if g[0] <= k1 and g[1] >= k0]
        if not cut:
            continue
        text = ", ".join(f"{a}-{b}" for a, b in cut)
        reason = f"launch {launch['index']}: frames missing in steps {text}"
        for key in launch:
            if key not in ("index", "request_time_s"):
                launch[key] = None
        launch["withheld"] = reason
        reasons.append(reason)
    return reasons


def compute_metrics(trace: Trace, scenario: dict[str, Any] | None = None) -> dict[str, Any]:
    """The run's figures; a launch or stop that a gap of the log cuts has its figures withheld
    (null, with the reason), and so have the sums over the whole log. `scenario`: the run's
    scenario.json (the total ratio and the clutch's open threshold; else the defaults)."""
    signals = launch_signals(trace)
    launches = [
        {k: v for k, v in asdict(m).items() if k != "min_position_m"}
        for m in (launch_metrics(signals) if signals is not None else [])
    ]
    completeness = trace.completeness
    gaps = completeness.gap_steps() if completeness is not None else []
    end_s = float(signals.t_s[-1]) if signals is not None and len(signals.t_s) else 0.0
    withheld = _withhold_cut_launches(launches, gaps, end_s)
    ratio, open_threshold_mm = run_constants(scenario)
    standing = standstill_signals(trace, ratio)
    stops, stops_withheld = stop_figures(standing, gaps)
    whole = [x for x in launches if "withheld" not in x]
    first = launches[0] if launches else {}
    # stall and minimum engine speed from one source, the plant's truth (not the ECU's frames,
    # which end when the ECU does)
    _, stalled = trace.get("HIL_TruthEngine", "Stalled")
    _, we_min = trace.get("HIL_TruthEngine", "MinEngineSpeed")
    _, tfc = trace.get("HIL_Truth", "TrueClutchTorque")
    _, slip = trace.get("HIL_Truth", "SlipSpeed")
    _, kiss_true = trace.get("HIL_Truth", "TrueKissPoint")
    _, kiss_est = trace.get("TCU_IdentStatus", "KissPointEstimate")
    _, iters = trace.get("TCU_IdentStatus", "Iterations")
    _, step_us = trace.get("TCU_Diag", "StepTime")
    _, misses = trace.get("TCU_Diag", "DeadlineMisses")
    _, qp = trace.get("TCU_Diag", "QpStatus")

    def num(values: np.ndarray, fn: Any) -> float | None:
        return float(fn(values)) if len(values) else None

    jerks = [x["max_jerk_m_s3"] for x in whole]
    k_true = float(kiss_true[-1]) if len(kiss_true) else None
    k_est = float(kiss_est[-1]) if len(kiss_est) else None
    return {
        "engagement_time_s": first.get("engagement_time_s"),
        "lockup_reached": (
            bool(launches) and all(np.isfinite(x["lockup_time_s"]) for x in launches)
        )
        if not withheld
        else None,
        "stalled": bool(np.any(stalled > 0.5)) if len(stalled) else None,
        "min_engine_speed_rad_s": num(we_min, np.min),
        "lockup_slip_accel_rad_s2": first.get("slip_accel_at_lockup_rad_s2"),
        "max_jerk_m_s3": max(jerks) if jerks else None,
        "dissipated_energy_j": float(np.sum(tfc * slip) * STEP_S)
        if len(tfc) and not gaps
        else None,
        "kisspoint_true_mm": k_true,
        "kisspoint_estimate_mm": k_est,
        "kisspoint_error_mm": (k_est - k_true)
        if k_est is not None and k_true is not None
        else None,
        "kisspoint_error_after_first_launch_mm": first.get("kisspoint_error_mm"),
        "id_iterations_max": int(np.max(iters)) if len(iters) else None,
        "tcu_step_us_p50": num(step_us, lambda v: np.percentile(v, 50)),
        "tcu_step_us_p99": num(step_us, lambda v: np.percentile(v, 99)),
        "deadline_misses": int(misses[-1]) if len(misses) else None,
        "qp_fallbacks": int(np.sum((qp == 1) | (qp == 2) | (qp == 4))) if len(qp) else None,
        **estimate_and_request_figures(trace),
        **vehicle_figures(trace, signals, bool(gaps)),
        "node_phases": {name: asdict(fig) for name, fig in node_phases(trace.frame_times).items()},
        "frames_logged": trace.frames_logged,
        "frames_rejected": trace.frames_rejected,
        "frames_rejected_by_reason": trace.rejected_by_reason,
        "simulated_s": float(trace.series["HIL_Truth"]["t_s"][-1])
        if trace.has("HIL_Truth")
        else None,
        "launches": launches,
        **launch_summaries(launches),
        **stops,
        "reactions": drag_reactions(trace, standing, open_threshold_mm),
        **(completeness.as_dict() if completeness is not None else {"log_complete": None}),
        "figures_withheld": withheld
        + stops_withheld
        + (["dissipated_energy_j: the log has gaps"] if gaps else []),
    }


def write_report(
    run_dir: str | os.PathLike[str],
    protocol: Protocol | None = None,
    *,
    figures: bool = True,
    figure_process: FigureProcess | None = None,
) -> dict[str, Any]:
    """Read ``bus.log`` of a run folder, write ``metrics.json`` and, with `figures`, the figures
    (`write_figures`, by `figure_process` if given; ``metrics["figures"]`` lists those
    written); return the metrics.
    The log is decoded with `protocol`, by default the folder's DBC (`hil.runfolder.dbc.run_protocol`:
    its copy, else the packaged one)."""
    run_dir = Path(run_dir)
    protocol = protocol or run_protocol(run_dir)
    verdicts = read_verdicts(run_dir)  # the figures from authentic frames only
    audit = LogAudit(
        protocol,
        lockstep=run_clock(run_dir) == "lockstep",
        first_step=0,
        injected=[*injected_gaps(run_dir, protocol), *wire_gaps(run_dir)],
        authenticated=verdicts is not None,
        require_end=is_rig_run(run_dir),
    )
    trace = load_trace(run_dir / "bus.log", protocol, audit, verdicts)
    scenario = _scenario(run_dir)
    metrics = compute_metrics(trace, scenario)
    if figures and figure_process is not None:  # drawn there while the rest is computed here
        figure_process.draw(figure_specs(trace, run_dir, metrics))
    metrics["authentication"] = authentication_summary(run_dir, verdicts)
    metrics["protocol"] = protocol.version  # of the DBC the log was decoded with
    nodes = {}
    reactions: list[dict[str, Any]] = []
    for path in sorted((run_dir / "nodes").glob("*.json")):
        data = json.loads(path.read_text())
        reactions.extend(_reactions(path.stem, data.get("events") or []))
        nodes[path.stem] = {
            k: data.get(k)
            for k in (
                "clock",
                "steps",
                "deadline_misses",
                "reply_timeouts",
                "jitter_us",
                "step_us",
                "rx_rejected",
                "rx_errors",
                "intruders",
            )
        }
    if nodes:
        metrics["nodes"] = nodes
    # frames of a node's own ids that it did not send (hil.node.foreign), by node, id and reason
    metrics["intruders"] = {role: n["intruders"] for role, n in nodes.items() if n.get("intruders")}
    reactions += metrics.get("reactions", [])  # the TCU's drag reactions, from the log
    metrics["reactions"] = sorted(reactions, key=lambda r: (r["t_s"] or 0.0, r["node"]))
    status = run_dir / "run_status.json"
    if status.exists():  # written by hil run: run_complete, and failed_node after a failure
        metrics.update(json.loads(status.read_text()))
    wire = run_dir / WIRE_FILE
    if wire.exists():  # written by a run on a CAN wire model (`hil.run.wire`)
        figures = metrics["wire"] = json.loads(wire.read_text())
        for key in ("bus_load_pct", "late", "lost"):  # for a campaign's checks
            metrics[f"wire_{key}"] = figures[key]
    standing = standstill_signals(trace, run_constants(scenario)[0])
    metrics["faults"] = fault_reactions(run_dir, trace.series, standing)
    if not figures:
        written: list[Path] = []
    elif figure_process is not None:
        written = figure_process.wait()
    else:
        written = write_figures(trace, run_dir, metrics)
    metrics["figures"] = [p.name for p in written]
    metrics = _json_safe(metrics)
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    return metrics


WIRE_FILE = "wire.json"
"""A run's CAN wire figures (`hil.run.wire.FILE`)."""


def wire_gaps(run_dir: Path) -> list[tuple[int, str]]:
    """(step, message) of every frame a run's CAN wire model lost (a full transmit queue) or
    delivered after its step, widened by its ``gap_window`` (steps before, after): gaps of the
    log that are the wire's, as a fault's are the fault's. A late frame lands after a later
    tick, and after a gap the frames still queued (at most a transmit queue's worth) come out
    of their steps, so the log's step grid of the message shifts around the gap."""
    path = run_dir / WIRE_FILE
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    before, after = data.get("gap_window") or (0, 0)
    return [
        (k, name)
        for name, ranges in (data.get("gap_steps") or {}).items()
        for a, b in ranges
        for k in range(a + before, b + after + 1)
    ]


def _reactions(node: str, events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A node's input timeouts with its safe reaction, and when each input came back."""
    out: list[dict[str, Any]] = []
    for e in events:
        if e.get("event") == "timeout":
            out.append(
                {
                    "node": node,
                    "t_s": e.get("t_s"),
                    "message": e.get("message"),
                    "reaction": e.get("reaction", "safe reaction"),
                    "recovered_t_s": None,
                }
            )
        elif e.get("event") == "recovered":
            for r in reversed(out):
                if r["message"] == e.get("message") and r["recovered_t_s"] is None:
                    r["recovered_t_s"] = e.get("t_s")
                    break
    return out


def is_rig_run(run_dir: Path) -> bool:
    """A folder that `hil run` or `hil sim` made (its scenario.json is written at the start):
    its log must end with the end-of-run tick. A log of another recorder (`hil monitor`) is
    not a rig run."""
    return (run_dir / "scenario.json").is_file()


def _scenario(run_dir: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((run_dir / "scenario.json").read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def run_clock(run_dir: Path) -> str | None:
    """The clock of a run folder (provenance.json, else a node's statistics); None if unknown."""
    candidates = [run_dir / "provenance.json", *sorted((run_dir / "nodes").glob("*.json"))]
    for path in candidates:
        try:
            clock = json.loads(path.read_text()).get("clock")
        except (OSError, ValueError, AttributeError):
            continue
        if clock in ("lockstep", "realtime"):
            return str(clock)
    return None


def _json_safe(value: Any) -> Any:
    """NaN and infinities become null: metrics.json stays strict JSON."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
