"""A run's figures, as `hil.analysis.draw` draws them (`figure_specs`): torques (Fig. 5),
speeds (Fig. 6), throwout bearing and kiss-point, and the clutch-torque estimate against the
truth, each read at a glance:

- every trace visible: a measured or true signal is a wide light band, the commanded, reference
  or estimated one a thin line on it (an estimate on the truth no longer hides it);
- the axes show the launch: a panel's range is its lines' over the run, but the clutch-torque
  set-point counts only while the TCU launches (LAUNCH, LOCKUP: after lock-up it holds the
  clutch closed at the set-point's maximum, 420 Nm, which squashed the launch); a line beyond
  the range says so in the panel;
- the speed references only where they exist (the TCU launching: LAUNCH, LOCKUP);
- each launch request (dashed: the driver's) and lock-up (solid: the TCU entering ENGAGED)
  marked, each fault window shaded (from ``faults.json``); the run named under the title
  (scenario, seed, clock, commit).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.values import TcuState
from hil.analysis.draw import FigureSpec, Line, Marker, Span, draw_figures
from hil.analysis.trace import Trace
from hil.protocol.values import ClutchState

__all__ = ["figure_specs", "on_truth_base", "write_figures"]

SLIPPING = int(ClutchState.SLIPPING)
LAUNCHING = (int(TcuState.LAUNCH), int(TcuState.LOCKUP))
"""The TCU states in which the speed references are the MPC's (elsewhere they are not set)."""
BAND = {"width": 4.0, "alpha": 0.35}
"""A measured or true signal: a wide light band under the thin lines."""
TO_LOCKUP = {"range": "to lock-up"}
"""A line whose values count for its panel's range only from launch request to lock-up."""

_LINE_FIGURES: tuple[
    tuple[str, str, tuple[tuple[str, tuple[tuple[str, str, str, str, dict[str, Any]], ...]], ...]],
    ...,
] = (
    (
        "torques.png",
        "Clutch and engine torques (paper Fig. 5)",
        (
            (
                "torque [Nm]",
                (
                    ("HIL_Truth", "TrueClutchTorque", "T_fc true", "g-", BAND),
                    ("ECU_EngineStatus", "EngineTorqueActual", "T_e engine", "r-", BAND),
                    (
                        "TCU_ControlStatus",
                        "ClutchTorqueSetpoint",
                        "T_fc set-point",
                        "k-",
                        TO_LOCKUP,
                    ),
                    ("TCU_ControlStatus", "ClutchTorqueEstimate", "T_fc estimate (16b)", "b--", {}),
                ),
            ),
        ),
    ),
    (
        "speeds.png",
        "Engine and clutch speeds (paper Fig. 6)",
        (
            (
                "speed [rad/s]",
                (
                    ("ECU_EngineStatus", "EngineSpeed", "w_engine", "k-", BAND),
                    ("PLANT_Driveline", "ClutchSpeed", "w_clutch", "b-", BAND),
                    ("TCU_ControlStatus", "EngineSpeedRef", "w_engine reference", "m--", {}),
                    ("TCU_ControlStatus", "ClutchSpeedRef", "w_clutch reference", "r--", {}),
                ),
            ),
        ),
    ),
    (
        "throwout.png",
        "Throwout bearing and kiss-point",
        (
            (
                "position [mm]",
                (
                    ("PLANT_Driveline", "ThrowoutPosMeas", "x_to measured", "b-", BAND),
                    ("TCU_ClutchCmd", "ThrowoutPosCmd", "x_to command", "k-", {}),
                ),
            ),
            (
                "kiss-point [mm]",
                (
                    ("HIL_Truth", "TrueKissPoint", "true", "g-", BAND),
                    ("TCU_IdentStatus", "KissPointEstimate", "estimate (trust region)", "r-", {}),
                ),
            ),
        ),
    ),
)
"""File, title, panels (y label; message, signal, label, style, band or not), bands first."""
REFERENCES = {"EngineSpeedRef", "ClutchSpeedRef"}


def on_truth_base(trace: Trace, message: str, signal: str) -> np.ndarray:
    """A signal sampled on HIL_Truth's steps (its last value at or before each; NaN before)."""
    t = trace.series["HIL_Truth"]["t_s"]
    return _sampled(trace, message, signal, t)


def _sampled(trace: Trace, message: str, signal: str, t: np.ndarray) -> np.ndarray:
    ts, values = trace.get(message, signal)
    if not len(values):
        return np.full_like(t, np.nan, dtype=float)
    idx = np.searchsorted(ts, t + 1e-9, side="right") - 1
    return np.where(idx >= 0, values[np.clip(idx, 0, None)], np.nan)


def _line(trace: Trace, message: str, signal: str, label: str, style: str, opts: dict) -> Line:
    t, y = trace.get(message, signal)
    if signal in REFERENCES and len(t):  # only while the MPC sets them
        state = _sampled(trace, "TCU_ClutchCmd", "TcuState", t)
        y = np.where(np.isin(state, LAUNCHING), y, np.nan)
    looks = {k: v for k, v in opts.items() if k in ("width", "alpha")}
    return Line(t, np.asarray(y, dtype=float), label, style, **looks)


def _ylim(lines: tuple[Line, ...], to_lockup: set[str], trace: Trace) -> tuple[float, float] | None:
    """The panel's range, a line of `to_lockup` counted only while the TCU launches (LAUNCH,
    LOCKUP); None (matplotlib's own range) for a panel without such a line."""
    if not to_lockup & {line.label for line in lines}:
        return None
    values = []
    for line in lines:
        if not len(line.t):
            continue
        keep = np.ones(len(line.t), dtype=bool)
        if line.label in to_lockup:
            keep = np.isin(_sampled(trace, "TCU_ClutchCmd", "TcuState", line.t), LAUNCHING)
        pick = line.y[keep]
        values.append(pick[np.isfinite(pick)])
    joined = np.concatenate(values) if values else np.array([])
    if not len(joined):
        return None
    lo, hi = float(joined.min()), float(joined.max())
    pad = 0.06 * max(hi - lo, 1e-6)
    return lo - pad, hi + pad


def _rising(t: np.ndarray, on: np.ndarray) -> list[float]:
    """The times where `on` becomes true."""
    if not len(t):
        return []
    was = np.concatenate(([False], on[:-1]))
    return [float(x) for x in t[on & ~was]]


def _marks(trace: Trace, run_dir: Path) -> tuple[tuple[Marker, ...], tuple[Span, ...]]:
    """Each launch request (the driver's) and lock-up (the TCU entering ENGAGED), each fault
    window (``faults.json``)."""
    t, request = trace.get("DRIVER_Input", "LaunchRequest")
    markers = [Marker(x, "launch request", "--") for x in _rising(t, np.asarray(request) > 0.5)]
    t, state = trace.get("TCU_ClutchCmd", "TcuState")
    engaged = np.asarray(state) == int(TcuState.ENGAGED)
    markers += [Marker(x, "lock-up", "-") for x in _rising(t, engaged)]
    spans = []
    path = run_dir / "faults.json"
    specs = json.loads(path.read_text()) if path.exists() else []
    for spec in specs:
        start = spec.get("start_s")
        if start is None:
            continue
        duration = spec.get("duration_s")
        end = float(start) + float(duration) if duration is not None else float("inf")
        spans.append(Span(float(start), end, f"fault: {spec.get('kind')}"))
    return tuple(markers), tuple(spans)


def run_name(run_dir: Path) -> str:
    """The run, named: scenario, seed, clock, commit (from its ``scenario.json`` and
    ``provenance.json``), what a figure says under its title."""
    parts = []
    for name, read in (("scenario.json", _scenario_part), ("provenance.json", _provenance_part)):
        path = run_dir / name
        if path.exists():
            try:
                parts += read(json.loads(path.read_text()))
            except (ValueError, AttributeError, TypeError):
                continue
    return " | ".join(parts) + f" | {run_dir.name}" if parts else run_dir.name


def _scenario_part(data: dict[str, Any]) -> list[str]:
    seed = (data.get("run") or {}).get("seed")
    return [f"{data.get('name')}, seed {seed}"]


def _provenance_part(data: dict[str, Any]) -> list[str]:
    run, project = data.get("run") or {}, data.get("project") or {}
    commit = (project.get("commit") or "")[:7] or "no commit"
    return [f"{run.get('kind')} ({run.get('clock')} clock)", f"{project.get('name')} {commit}"]


def figure_specs(trace: Trace, run_dir: Path, metrics: dict[str, Any]) -> list[FigureSpec]:
    """Every figure of the run (see the module docstring), from its trace and `metrics` (the
    estimate's figures)."""
    markers, spans = _marks(trace, run_dir)
    name = run_name(run_dir)
    specs = []
    for file, title, panels in _LINE_FIGURES:
        drawn = tuple(
            (ylabel, tuple(_line(trace, *entry) for entry in entries)) for ylabel, entries in panels
        )
        to_lockup = {e[2] for _, entries in panels for e in entries if e[4] is TO_LOCKUP}
        ylims = tuple(_ylim(lines, to_lockup, trace) for _, lines in drawn)
        specs.append(FigureSpec(run_dir / file, title, drawn, name, markers, spans, ylims))
    specs.append(_estimate_spec(trace, run_dir / "estimate.png", metrics, (name, markers, spans)))
    return specs


def write_figures(trace: Trace, run_dir: Path, metrics: dict[str, Any]) -> list[Path]:
    """`figure_specs` drawn in this process (`draw_figures`: [] without matplotlib)."""
    return draw_figures(figure_specs(trace, run_dir, metrics))


def _estimate_spec(
    trace: Trace, path: Path, figures: dict[str, Any], marks: tuple[str, tuple, tuple]
) -> FigureSpec:
    """The clutch-torque estimate (16b) against the truth, and their difference while slipping."""
    t, truth = trace.get("HIL_Truth", "TrueClutchTorque")
    est = on_truth_base(trace, "TCU_ControlStatus", "ClutchTorqueEstimate") if len(t) else t
    _, state = trace.get("HIL_Truth", "ClutchState")
    err = np.where(state == SLIPPING, est - truth, np.nan) if len(t) else t
    rms, peak = figures.get("estimate_rms_nm"), figures.get("estimate_max_nm")
    title = "Clutch-torque estimate (16b) against the truth"
    if rms is not None:
        title += (
            f": in slip RMS {rms:.2f} Nm, max {peak:.1f} Nm, "
            f"lag {figures.get('estimate_lag_steps')} steps"
        )
    name, markers, spans = marks
    panels = (
        (
            "torque [Nm]",
            (
                Line(t, truth, "T_fc true (HIL_Truth)", "g-", **BAND),
                Line(t, est, "T_fc estimate", "b--"),
            ),
        ),
        ("estimate - true [Nm]", (Line(t, err, "error while slipping", "r-"),)),
    )
    return FigureSpec(path, title, panels, name, markers, spans)
