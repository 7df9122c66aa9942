"""A bus log decoded into signal arrays (`Trace`, `load_trace`), and two logs compared frame by
frame (`trace_differences`).

Time base: every 10 ms message is stamped with the step of the plant's ``HIL_Tick`` frames, so
lockstep runs (whose wall-clock timestamps are compressed) and realtime runs are read alike: a
plant frame belongs to the tick that follows it, an ECU or TCU frame to the tick before it.
"""

from __future__ import annotations

import os
from array import array
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any

import numpy as np

from firmware_sim.timebase import STEP_S
from hil.analysis.audit import Completeness, LogAudit
from hil.analysis.columns import CHUNK, Column, Columns
from hil.analysis.decode import decode_log
from hil.analysis.phase import PHASE_FRAMES, FrameTimes
from hil.protocol import Decoded, Protocol
from hil.protocol.messages import CanMessage, HilTick, signal_fields
from hil.protocol.values import RunState


@dataclass
class Trace:
    """Decoded signals per message, each read as a float64 numpy array (held as the DBC's raw
    integers, `hil.analysis.columns`), with the step time ``t_s`` (one read-only array for the
    messages logged at the same steps); the cryptographic PDUs are not in it."""

    series: dict[str, Mapping[str, np.ndarray]]
    frames_logged: int
    frames_rejected: int
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    frame_times: Iterable[tuple[float, str]] = ()
    """(timestamp, message name) in log order of the frames `hil.analysis.phase` reads (the
    tick and `PHASE_FRAMES`)."""
    completeness: Completeness | None = None

    def get(self, message: str, signal: str) -> tuple[np.ndarray, np.ndarray]:
        data = self.series.get(message)
        if data is None or signal not in data:
            return np.zeros(0), np.zeros(0)
        return data["t_s"], data[signal]

    def has(self, message: str) -> bool:
        return message in self.series and len(self.series[message]["t_s"]) > 0


class _Columns:
    """One message's signals as they are decoded: its steps, and a `Column` per DBC signal of
    its typed class (`hil.protocol.messages.signal_fields`), compact (`hil.analysis.columns`)."""

    def __init__(self, message: CanMessage, protocol: Protocol) -> None:
        fields = signal_fields(type(message))
        layouts = {s.signal: s for s in protocol.codec_of(message).layouts}
        self.keys = tuple(sig for _, sig in fields)
        self.steps = array("i")
        self.columns = tuple(Column(layouts[k].scale, layouts[k].offset) for k in self.keys)
        self._buffers = tuple(c.buffer for c in self.columns)
        self._values = attrgetter(*(name for name, _ in fields)) if fields else (lambda _m: ())
        self._single = len(fields) == 1  # attrgetter of one name: the value, not a tuple

    def add(self, step: int, message: CanMessage) -> None:
        buffers = self._buffers
        self.steps.append(step)
        values: Any = self._values(message)
        if self._single:
            buffers[0].append(values)
        else:
            for buffer, value in zip(buffers, values, strict=True):
                buffer.append(value)
        if len(self.steps) % CHUNK == 0:
            for column in self.columns:
                column.flush()

    def arrays(self, times: _SharedTimes) -> Columns:
        return Columns(times.of(self.steps), dict(zip(self.keys, self.columns, strict=True)))


class _SharedTimes:
    """``t_s`` arrays (step x STEP_S), one object for the messages logged at the same steps
    (most are logged every step: one array, not one each)."""

    def __init__(self) -> None:
        self._made: dict[bytes, np.ndarray] = {}

    def of(self, steps: array[int]) -> np.ndarray:
        key = steps.tobytes()
        t = self._made.get(key)
        if t is None:
            t = self._made[key] = np.frombuffer(steps, dtype=np.int32) * STEP_S
            t.flags.writeable = False  # shared: nobody may change it in place
        return t


def load_trace(
    log_path: str | os.PathLike[str],
    protocol: Protocol,
    audit: LogAudit | None = None,
    verdicts: Sequence[str] | None = None,
) -> Trace:
    """The trace of a log; with `verdicts` (`hil.analysis.auth_verdicts`) of its authentic frames only.
    One streaming pass: the log is never held, only each signal's values (the cryptographic
    PDUs' MACs and freshness values are not signals of the system: checked, not kept)."""
    plant_messages = set(protocol.sent_by("PLANT")) - {HilTick.NAME}
    crypto = protocol.crypto_names  # MAC carriers: no signal of the system
    rows: dict[str, _Columns] = {}
    state = {"tick": -1}
    frame_times = FrameTimes((HilTick.NAME, *PHASE_FRAMES))

    def on_frame(where: str, frame: Decoded) -> None:
        frame_times.add(frame.timestamp, frame.name)
        if isinstance(frame.message, HilTick):
            if frame.message.run_state is RunState.RUNNING:
                state["tick"] = frame.message.step_index
            return
        name = frame.name
        if name in crypto:
            return
        step = state["tick"] + 1 if name in plant_messages else state["tick"]
        columns = rows.get(name)
        if columns is None:
            columns = rows[name] = _Columns(frame.message, protocol)
        columns.add(max(step, 0), frame.message)

    summary = decode_log(log_path, protocol, on_frame=on_frame, audit=audit, verdicts=verdicts)
    times = _SharedTimes()
    return Trace(
        {name: columns.arrays(times) for name, columns in rows.items()},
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
