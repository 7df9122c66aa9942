"""The report's console lines (`summary_lines`): the figures of metrics.json as `hil sim`,
`hil run` and `hil report` print them."""

from __future__ import annotations

from typing import Any

from hil.analysis.audit import ENDED_EARLY, ranges_text
from hil.analysis.fault_reactions import fault_lines


def summary_lines(metrics: dict[str, Any]) -> list[str]:
    def f(key: str, fmt: str = "{:.3f}", unit: str = "") -> str:
        v = metrics.get(key)
        return "n/a" if v is None else fmt.format(v) + unit

    return [
        f"engagement time      {f('engagement_time_s', '{:.2f}', ' s')}",
        f"stalled              {metrics.get('stalled')}   (min engine speed {f('min_engine_speed_rad_s', '{:.1f}', ' rad/s')})",
        f"slip accel at lockup {f('lockup_slip_accel_rad_s2', '{:.1f}', ' rad/s^2')}",
        f"max jerk             {f('max_jerk_m_s3', '{:.2f}', ' m/s^3')} (whole run {f('max_jerk_run_m_s3', '{:.2f}', ' m/s^3')}; roll-back {f('rollback_m', '{:.3f}', ' m')})",
        f"engine speed         max {f('max_engine_speed_rad_s', '{:.1f}', ' rad/s')} (true)",
        f"vehicle mass         estimate {f('mass_estimate_kg', '{:.0f}', ' kg')} +- {f('mass_std_kg', '{:.0f}', ' kg')}, true {f('mass_true_kg', '{:.0f}', ' kg')}, error {f('mass_error', '{:+.1%}')}",
        f"dissipated energy    {f('dissipated_energy_j', '{:.0f}', ' J')}",
        f"clutch-torque est.   RMS {f('estimate_rms_nm', '{:.2f}', ' Nm')}, max {f('estimate_max_nm', '{:.1f}', ' Nm')} in slip, lag {metrics.get('estimate_lag_steps')} steps",
        f"torque request       max step {f('torque_request_step_max_nm', '{:.1f}', ' Nm')}, {metrics.get('torque_request_step_violations')} above 20 Nm, {metrics.get('torque_request_bound_violations')} outside [-73, 320] Nm",
        f"kiss-point           estimate {f('kisspoint_estimate_mm', '{:.3f}', ' mm')}, true {f('kisspoint_true_mm', '{:.3f}', ' mm')}, error {f('kisspoint_error_mm', '{:+.3f}', ' mm')}",
        f"identification       max {metrics.get('id_iterations_max')} iterations per slot",
        f"first grip           kiss error {f('kiss_error_at_first_grip_max_mm', '{:.3f}', ' mm')}, friction scale error {f('friction_scale_error_at_first_grip_max', '{:.3f}')} (at lock-up {f('friction_scale_error_max', '{:.3f}')}), largest of {len(metrics.get('launches') or [])} launches",
        f"standstill           {len(metrics.get('stops') or [])} stops: clutch max {f('standstill_clutch_torque_max_nm', '{:.1f}', ' Nm')} ({f('standstill_learning_clutch_torque_max_nm', '{:.1f}', ' Nm')} learning, longest {f('learning_duration_max_s', '{:.2f}', ' s')}), breakaway {metrics.get('standstill_breakaway')}",
        *_drag_lines(metrics.get("reactions") or []),
        f"TCU step             p50 {f('tcu_step_us_p50', '{:.0f}', ' us')}, p99 {f('tcu_step_us_p99', '{:.0f}', ' us')}, deadline misses {metrics.get('deadline_misses')}",
        f"frames               {metrics.get('frames_logged')} logged, {metrics.get('frames_rejected')} rejected, {metrics.get('lost_frames')} lost",
        f"authentication       {(metrics.get('authentication') or {}).get('state')}, verdicts {(metrics.get('authentication') or {}).get('verdicts', 'not verified')}",
        *_wire_lines(metrics.get("wire")),
        *_phase_lines(metrics.get("node_phases") or {}),
        *_log_lines(metrics),
        *fault_lines(metrics.get("faults") or []),
    ]


WIRE_SHOWN = ("TCU_ClutchCmd", "ECU_EngineStatus", "PLANT_Crank")
"""The messages whose latency the summary shows (all of them: ``metrics.json`` ``wire``)."""


def _wire_lines(wire: dict[str, Any] | None) -> list[str]:
    if not wire:
        return []
    rows = wire.get("messages") or {}
    lat = [
        f"{n} {r['p50_ms']:.2f}/{r['p99_ms']:.2f}/{r['max_ms']:.2f}"
        for n in WIRE_SHOWN
        if (r := rows.get(n)) and "p50_ms" in r
    ]
    return [
        f"wire                 {wire['wire']}: bus load {wire['bus_load_pct']:.1f} % (worst-case stuffing {wire['bus_load_worst_case_pct']:.1f} %), {wire['late']} frames late, {wire['lost']} lost",
        f"wire latency         p50/p99/max ms: {', '.join(lat)}",
    ]


def _drag_lines(reactions: list[dict[str, Any]]) -> list[str]:
    def g(v: Any) -> str:
        return "n/a" if v is None else f"{v:.2f} s"

    return [
        f"drag                 at {g(r.get('torque_over_5nm_t_s'))}: TCU FAULT (DRAG) at "
        f"{g(r.get('t_s'))} (latency {g(r.get('latency_s'))}), bearing open at "
        f"{g(r.get('bearing_open_t_s'))}, re-learning from {g(r.get('relearn_t_s'))}"
        for r in reactions
        if r.get("node") == "tcu" and str(r.get("reaction", "")).startswith("drag")
    ]


def _phase_lines(phases: dict[str, Any]) -> list[str]:
    """Realtime runs: each node's phase after the plant's step and its lost/doubled steps."""
    if not phases or all(
        p["periods_without"] == p["periods_with_more"] == 0 for p in phases.values()
    ):
        return []
    parts = []
    for name, p in phases.items():
        share = p.get("same_step_input_share")
        parts.append(
            f"{name.split('_')[0]} +{p['phase_ms'][1]:.1f} ms (p5-p95 {p['phase_ms'][0]:.1f}-"
            f"{p['phase_ms'][2]:.1f}), {p['periods_without']} lost / "
            f"{p['periods_with_more']} doubled"
            + ("" if share is None else f", {share:.0%} after the ECU's frame of its step")
        )
    return ["node phase           after the plant's step: " + "; ".join(parts)]


def _log_lines(metrics: dict[str, Any]) -> list[str]:
    if metrics.get("log_complete") is not False and not metrics.get("injected_gap_steps"):
        return []
    lines = []
    if metrics.get("log_complete") is False and metrics.get("missing_steps"):
        lines.append(f"LOG INCOMPLETE       missing steps {ranges_text(metrics['missing_steps'])}")
    if metrics.get("run_ended") is False:
        lines.append(f"LOG INCOMPLETE       {ENDED_EARLY}")
    if metrics.get("injected_gap_steps"):
        lines.append(
            f"injected gaps        steps {ranges_text(metrics['injected_gap_steps'])} (fault injection{', the wire model' if metrics.get('wire') else ''})"
        )
    lines += [f"withheld             {reason}" for reason in metrics.get("figures_withheld", [])]
    return lines
