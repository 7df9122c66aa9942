"""A bus log decoded into signal arrays (`Trace`, `load_trace`), and two logs compared frame by
frame (`trace_differences`).

Time base: every 10 ms message is stamped with the step of the plant's ``HIL_Tick`` frames, so
lockstep runs (whose wall-clock timestamps are compressed) and realtime runs are read alike: a
plant frame belongs to the tick that follows it, an ECU or TCU frame to the tick before it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from firmware_sim.timebase import STEP_S
from hil.analysis.audit import Completeness, LogAudit
from hil.analysis.decode import decode_log
from hil.protocol import Decoded, Protocol
from hil.protocol.messages import HilTick
from hil.protocol.values import RunState


@dataclass
class Trace:
    """Decoded signals per message as numpy arrays, with the step time ``t_s``."""

    series: dict[str, dict[str, np.ndarray]]
    frames_logged: int
    frames_rejected: int
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    frame_times: list[tuple[float, str]] = field(default_factory=list)
    """(timestamp, message name) of every decoded frame in log order (`hil.analysis.phase`)."""
    completeness: Completeness | None = None

    def get(self, message: str, signal: str) -> tuple[np.ndarray, np.ndarray]:
        data = self.series.get(message)
        if data is None or signal not in data:
            return np.zeros(0), np.zeros(0)
        return data["t_s"], data[signal]

    def has(self, message: str) -> bool:
        return message in self.series and len(self.series[message]["t_s"]) > 0


def load_trace(
    log_path: str | os.PathLike[str],
    protocol: Protocol,
    audit: LogAudit | None = None,
    verdicts: list[str] | None = None,
) -> Trace:
    """The trace of a log; with `verdicts` (`hil.analysis.auth_verdicts`) of its authentic frames only."""
    plant_messages = set(protocol.sent_by("PLANT")) - {HilTick.NAME}
    rows: dict[str, list[tuple[float, dict[str, float]]]] = {}
    state = {"tick": -1}

    frame_times: list[tuple[float, str]] = []

    def on_frame(where: str, frame: Decoded) -> None:
        frame_times.append((frame.timestamp, frame.name))
        if isinstance(frame.message, HilTick):
            if frame.message.run_state is RunState.RUNNING:
                state["tick"] = frame.message.step_index
            return
        step = state["tick"] + 1 if frame.name in plant_messages else state["tick"]
        rows.setdefault(frame.name, []).append((max(step, 0) * STEP_S, frame.signals))

    summary = decode_log(log_path, protocol, on_frame=on_frame, audit=audit, verdicts=verdicts)
    series = {}
    for name, items in rows.items():
        cols = {"t_s": np.array([t for t, _ in items])}
        for key in items[0][1]:
            cols[key] = np.array([float(s[key]) for _, s in items])
        series[name] = cols
    return Trace(
        series,
        summary.frames + summary.corrupt_lines,
        sum(summary.rejected.values()) + summary.corrupt_lines,
        dict(summary.rejected),
        frame_times,
        summary.completeness,
    )


#: Signals that measure the host, not the system: excluded when traces are compared.
TIMING_SIGNALS = frozenset({("TCU_Diag", "StepTime"), ("TCU_Diag", "DeadlineMisses")})


def trace_differences(
    log_a: str | os.PathLike[str],
    log_b: str | os.PathLike[str],
    protocol: Protocol,
    *,
    ignore: frozenset[tuple[str, str]] = TIMING_SIGNALS,
    limit: int = 10,
) -> list[str]:
    """Frame-by-frame comparison of two logs, message by message (timestamps and the order in
    which different senders' frames interleave are not compared). Returns the differences found
    (at most `limit`); an empty list means the traces are equal."""

    def frames(path: str | os.PathLike[str]) -> dict[str, list[Mapping[str, object]]]:
        out: dict[str, list[Mapping[str, object]]] = {}
        summary = decode_log(
            path, protocol, on_frame=lambda _w, f: out.setdefault(f.name, []).append(f.signals)
        )
        if summary.problems:
            out["<problems>"] = [{"text": summary.text()}]
        return out

    a, b = frames(log_a), frames(log_b)
    diffs: list[str] = []
    for name in sorted(set(a) | set(b)):
        fa, fb = a.get(name, []), b.get(name, [])
        if len(fa) != len(fb):
            diffs.append(f"{name}: {len(fa)} frames vs {len(fb)}")
        for i, (x, y) in enumerate(zip(fa, fb, strict=False)):
            bad = [k for k in x if (name, k) not in ignore and x.get(k) != y.get(k)]
            if bad:
                k = bad[0]
                diffs.append(f"{name} frame {i}: {k} = {x[k]} vs {y.get(k)}")
                break
        if len(diffs) >= limit:
            break
    return diffs
