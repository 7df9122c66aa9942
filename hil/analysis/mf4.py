"""A run as an ASAM MDF 4 measurement of physical signals (`export_mf4`, ``hil export mf4``).

What `hil decode` prints, as the calibration tools read it (asammdf's GUI, CANape): one
channel group per message, named after it, with a channel ``<Message>.<Signal>`` per signal at
the frames' times: the physical value, its unit, the DBC's comment, a value table as the
channel's value-to-text conversion, and ``<Message>.AliveCounter`` for an E2E-protected one.
Each group has ``<Message>.SecOC``, the frame's SecOC verdict (`hil.analysis.auth_verdicts`:
0 authentic, 1 not authenticated, as text); frames judged forged or stale are no message's
but go to the group ``SecOC_rejected`` (their id and verdict), and the fault record
(``faults.jsonl``) to the group ``Faults`` (each event's time, fault text and step). Frames a
receiver would reject (CRC, counter, range) are left out, as `hil decode` leaves them out.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.auth_verdicts import FORGED, VERDICTS, read_verdicts
from hil.analysis.decode import DecodeSummary, LogProblem, decode_log, iter_frames
from hil.errors import UsageError
from hil.protocol import Decoded, Protocol
from hil.runfolder.dbc import run_protocol

__all__ = ["MF4_FILE", "Mf4Missing", "export_mf4"]

MF4_FILE = "signals.mf4"
FAULTS_FILE = "faults.jsonl"
NOT_VERIFIED = len(VERDICTS)
"""The SecOC channel's value for a frame of a run without verdicts (``--no-auth``)."""


class Mf4Missing(UsageError, ImportError):
    """asammdf is not installed (``pip install 'clutch-hil[mf4]'``)."""


class _Columns:
    """A message's frames as columns: their times, each signal's values, their verdicts."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.values: dict[str, list[Any]] = defaultdict(list)
        self.verdicts: list[int] = []


def _collect(run_dir: Path, protocol: Protocol) -> tuple[dict[str, _Columns], _Columns]:
    """Every decoded frame by message, and the frames judged forged or stale (their ids)."""
    verdicts = read_verdicts(run_dir)
    by_message: dict[str, _Columns] = defaultdict(_Columns)
    summary = DecodeSummary()

    def on_frame(where: str, frame: Decoded) -> None:  # noqa: ARG001
        columns = by_message[frame.name]
        columns.t.append(frame.timestamp)
        if frame.counter is not None:
            columns.values["AliveCounter"].append(frame.counter)
        for name, value in frame.signals.items():
            columns.values[name].append(value)
        index = summary.frames - 1
        verdict = verdicts[index] if verdicts is not None and index < len(verdicts) else None
        columns.verdicts.append(VERDICTS.index(verdict) if verdict is not None else NOT_VERIFIED)

    log = run_dir / "bus.log"
    decode_log(log, protocol, on_frame=on_frame, verdicts=verdicts, summary=summary)
    rejected = _Columns()
    if verdicts is not None:
        frames = (m for _, m in iter_frames(log) if not isinstance(m, LogProblem))
        for frame, verdict in zip(frames, verdicts, strict=False):
            if verdict in FORGED:
                rejected.t.append(frame.timestamp)
                rejected.values["Id"].append(frame.arbitration_id)
                rejected.verdicts.append(VERDICTS.index(verdict))
    return by_message, rejected


def export_mf4(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Write the run folder's signals as MF4 (default ``signals.mf4`` in it); its path."""
    try:
        from asammdf import MDF, Signal  # noqa: PLC0415 (an extra: mf4)
    except ImportError as exc:
        raise Mf4Missing("hil export mf4 needs asammdf: pip install 'clutch-hil[mf4]'") from exc
    run_dir = Path(run_dir)
    protocol = run_protocol(run_dir)
    by_message, rejected = _collect(run_dir, protocol)
    mdf = MDF(version="4.10")
    for name in sorted(by_message, key=lambda n: protocol.spec(n).frame_id):
        columns = by_message[name]
        message = protocol.database.get_message_by_name(name)
        t = np.asarray(columns.t, dtype=float)
        signals = [
            _signal(Signal, name, signal, values, t, message)
            for signal, values in columns.values.items()
        ]
        signals.append(_verdict_channel(Signal, f"{name}.SecOC", columns.verdicts, t))
        mdf.append(signals, acq_name=name, comment=message.comment or name)
    if rejected.t:
        t = np.asarray(rejected.t, dtype=float)
        ids = np.asarray(rejected.values["Id"], dtype=np.uint32)
        frames = [
            Signal(ids, t, name="SecOC_rejected.Id", comment="the id of a frame judged forged or stale"),
            _verdict_channel(Signal, "SecOC_rejected.SecOC", rejected.verdicts, t),
        ]  # fmt: skip
        mdf.append(frames, acq_name="SecOC_rejected", comment="frames no receiver takes")
    _append_faults(mdf, Signal, run_dir)
    path = Path(out) if out is not None else run_dir / MF4_FILE
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def _signal(
    signal_cls: Any, message: str, name: str, values: list[Any], t: np.ndarray, db_message: Any
) -> Any:
    sig = next((s for s in db_message.signals if s.name == name), None)
    samples = np.asarray([float(v) if isinstance(v, float) else int(v) for v in values])
    conversion = _texts(sig.choices) if sig is not None and sig.choices else None
    return signal_cls(
        samples,
        t,
        name=f"{message}.{name}",
        unit=(sig.unit or "") if sig is not None else "",
        comment=(sig.comment or "") if sig is not None else "E2E alive counter",
        conversion=conversion,
    )


def _verdict_channel(signal_cls: Any, name: str, codes: list[int], t: np.ndarray) -> Any:
    texts = {**dict(enumerate(VERDICTS)), NOT_VERIFIED: "not verified"}
    return signal_cls(
        np.asarray(codes, dtype=np.uint8), t, name=name, conversion=_texts(texts),
        comment="the frame's SecOC verdict (bus.auth)",
    )  # fmt: skip


def _texts(table: dict[Any, Any]) -> dict[str, Any]:
    """A value table as asammdf's value-to-text conversion."""
    out: dict[str, Any] = {}
    for i, (raw, text) in enumerate(sorted(table.items(), key=lambda kv: int(kv[0]))):
        out[f"val_{i}"] = int(raw)
        out[f"text_{i}"] = str(text).encode()
    return out


def _append_faults(mdf: Any, signal_cls: Any, run_dir: Path) -> None:
    path = run_dir / FAULTS_FILE
    if not path.exists():
        return
    events = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not events:
        return
    t = np.asarray([float(e.get("t_s") or 0.0) for e in events])
    texts = np.asarray([str(e.get("fault") or e.get("kind")).encode() for e in events])
    steps = np.asarray([int(e.get("step") or 0) for e in events])
    mdf.append(
        [
            signal_cls(
                texts,
                t,
                name="Faults.Fault",
                comment="the fault of the event (--fault text)",
                encoding="utf-8",
            ),  # fmt: skip
            signal_cls(steps, t, name="Faults.Step", comment="the step of the event"),
        ],
        acq_name="Faults",
        comment="the fault record (faults.jsonl)",
    )
