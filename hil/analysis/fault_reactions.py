"""What each fault of a run did and how the TCU reacted (metrics.json ``faults``), and the gaps
the faults made in the log on purpose (`injected_gaps`, the log audit's
``injected_gap_steps``), both from the run folder: ``faults.json`` (the faults),
``faults.jsonl`` (their events) and the bus log (the TCU's state, TCU_ClutchCmd.TcuState, and
its fault code, TCU_Diag.FaultCode).

A fault's reaction: the first TCU state of `REACTION_STATES` entered at or after the fault's
start (``tcu_state``; null: none), its latency in 10 ms cycles from the start
(``latency_cycles``), whether the TCU left that state again before the end of the run
(``recovered``) and when, counted from the end of the fault's window (``recovery_s``; from the
entry for a fault that lasts to the end of the run). ``fault_code`` is TCU_Diag's at the entry.

The latency is counted from ``reference_s`` (what it is: ``reference``): the fault's start, but
for a ``kiss_shift`` the drag it causes (the shift itself acts only where the bearing sits
past the moved kiss point): the first step at or after the start, up to the reaction, with true
clutch torque above 5 Nm while standing outside LEARNING (`hil.analysis.standstill.drag_onset`); if
there is none before the reaction, the reaction itself (latency 0). Without a reaction a
``kiss_shift``'s ``reference_s`` is still the drag's onset (null: no drag).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.timebase import STEP_S
from firmware_sim.values import FaultCode, TcuState
from hil.analysis.standstill import StandstillSignals, drag_onset
from hil.faults.plan import FaultPlan, first_step
from hil.faults.record import FILE, SPECS_FILE, iter_events
from hil.faults.spec import FaultSpec
from hil.protocol import Protocol

REACTION_STATES = (TcuState.FAULT,)
"""The TCU's reaction to a fault it detects: FAULT (torque request released, clutch to safe)."""


def run_faults(run_dir: Path) -> list[FaultSpec]:
    """The faults of a run folder (``faults.json``; none for a folder without it)."""
    path = run_dir / SPECS_FILE
    if not path.is_file():
        return []
    out = []
    for item in json.loads(path.read_text()):
        fields = {k: v for k, v in item.items() if k != "fault"}
        out.append(FaultSpec(**fields))
    return out


def _run_steps(run_dir: Path) -> int:
    try:
        data = json.loads((run_dir / "scenario.json").read_text())
        return int(round(float(data["run"]["duration_s"]) / STEP_S))
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def injected_gaps(run_dir: Path, protocol: Protocol | None = None) -> list[tuple[int, str]]:
    """(step, message) of every frame the run's faults kept from the log (or spoiled) on
    purpose: the events with a ``gap`` and what the faults keep off the wire by design (a
    blackout, a lost sensor, a node that is down)."""
    protocol = protocol or Protocol()
    gaps = {  # a spoiled frame's crypto PDU cannot be verified either
        (int(e["step"]), name)
        for e in iter_events(run_dir / FILE)
        if e.get("gap")
        for name in protocol.with_crypto(str(e["gap"]))
    }
    specs = run_faults(run_dir)
    if specs:
        plan = FaultPlan(specs, 0, protocol)
        for k in range(_run_steps(run_dir) + 1):
            gaps.update((k, name) for name in plan.absent("recorder", k))
        for s in plan.of(("restart",)):  # in realtime the fresh instance joins on its own clock
            end = first_step(s.end_s)
            gaps.update((end, name) for name in plan.protocol.sent_by(str(s.node).upper()))
    return sorted(gaps)


def fault_reactions(
    run_dir: Path,
    series: Mapping[str, Mapping[str, np.ndarray]],
    standing: StandstillSignals | None = None,
) -> list[dict[str, Any]]:
    """metrics.json ``faults``: each fault with its events and the TCU's reaction (`standing`:
    the truth a ``kiss_shift``'s drag onset is found in, `hil.analysis.report_stops`)."""
    counts: dict[str, int] = {}
    for e in iter_events(run_dir / FILE):  # streamed: a flood's record has millions
        counts[e.get("fault", "")] = counts.get(e.get("fault", ""), 0) + 1
    cmd = series.get("TCU_ClutchCmd", {})
    diag = series.get("TCU_Diag", {})
    out = []
    for spec in run_faults(run_dir):
        out.append(
            {
                "fault": spec.text,
                "kind": spec.kind,
                "target": spec.where,
                "start_s": spec.start_s,
                "duration_s": spec.duration_s,
                "events": counts.get(spec.text, 0),
                "reaction": reaction(spec, cmd, diag, standing),
            }
        )
    return out


def _reference(
    spec: FaultSpec, t_enter: float | None, standing: StandstillSignals | None
) -> tuple[float | None, str]:
    """(the time the latency counts from, what it is): see the module docstring."""
    if spec.kind != "kiss_shift":
        return spec.start_s, "fault start"
    if standing is None or not len(standing.t_s):
        return spec.start_s, "fault start (no truth to find the drag in)"
    t = standing.t_s
    k0 = int(np.searchsorted(t, spec.start_s - 1e-9))
    k1 = int(np.searchsorted(t, t_enter + 1e-9)) - 1 if t_enter is not None else len(t) - 1
    onset = drag_onset(standing, k0, k1)
    if onset is not None:
        return float(t[onset]), "drag: true clutch torque above 5 Nm standing, not learning"
    if t_enter is None:
        return None, "no drag: true clutch torque never above 5 Nm standing, not learning"
    return t_enter, "the reaction: no true clutch torque above 5 Nm before it"


def reaction(
    spec: FaultSpec,
    cmd: Mapping[str, np.ndarray],
    diag: Mapping[str, np.ndarray],
    standing: StandstillSignals | None = None,
) -> dict[str, Any]:
    none: dict[str, Any] = {
        "tcu_state": None,
        "latency_cycles": None,
        "recovered": None,
        "recovery_s": None,
        "fault_code": None,
    }
    if spec.kind == "kiss_shift":
        none["reference_s"], none["reference"] = _reference(spec, None, standing)
    if not cmd or not len(cmd.get("t_s", ())):
        return none
    t, state = cmd["t_s"], cmd["TcuState"]
    after = t >= spec.start_s - 1e-9
    hit = np.flatnonzero(after & np.isin(state, [int(s) for s in REACTION_STATES]))
    if not hit.size:
        return none
    i = int(hit[0])
    entered = int(state[i])
    t_enter = float(t[i])
    t_ref, ref_what = _reference(spec, t_enter, standing)
    left = np.flatnonzero((t > t_enter) & (state != entered))
    recovered = bool(left.size)
    recovery_s = None
    if recovered:
        t_leave = float(t[int(left[0])])
        base = t_enter if math.isinf(spec.end_s) else max(spec.end_s, t_enter)
        recovery_s = round(max(0.0, t_leave - base), 6)
    code = None
    if diag and len(diag.get("t_s", ())):
        at = np.flatnonzero(diag["t_s"] >= t_enter - 1e-9)
        if at.size:
            code = FaultCode(int(diag["FaultCode"][int(at[0])])).name
    return {
        "tcu_state": TcuState(entered).name,
        "latency_cycles": int(round((t_enter - float(t_ref or 0.0)) / STEP_S)),
        "recovered": recovered,
        "recovery_s": recovery_s,
        "fault_code": code,
        "reference_s": t_ref,
        "reference": ref_what,
    }


def fault_lines(faults: list[dict[str, Any]]) -> list[str]:
    """The report's console lines: each fault, its events and the TCU's reaction."""
    lines = []
    for f in faults:
        r = f["reaction"]
        if r["tcu_state"] is None:
            what = "TCU: no FAULT"
        else:
            since = " from the drag" if f["kind"] == "kiss_shift" else ""
            what = f"TCU {r['tcu_state']} ({r['fault_code']}) after {r['latency_cycles']} cycles"
            what += f"{since}, "
            if r["recovered"] and r["recovery_s"] is not None:
                what += f"recovered {r['recovery_s']:.2f} s after its end"
            else:
                what += "not recovered"
        lines.append(f"fault                {f['fault']}: {f['events']} events; {what}")
    return lines
