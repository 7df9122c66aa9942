"""Decoding of recorded bus traffic with the DBC.

Any log python-can reads (``.log`` candump, ``.asc``, ``.blf``, ``.csv``, ``.trc``, ...) is read
frame by frame; every frame goes through the same checks a receiving node applies (length, CRC,
alive counter, ranges). A bad frame or an unparseable line is reported with its position and
counted, and decoding goes on; a file that cannot be read at all raises `LogReadError`.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import can
from can.io.canutils import CanutilsLogReader

from hil import enable_mf4
from hil.analysis.audit import Completeness, LogAudit
from hil.errors import UsageError
from hil.protocol import Decoded, FrameError, Protocol, Receiver, RejectReason
from hil.protocol.e2e import COUNTER_SIGNAL

FORGED = frozenset({"failed MAC", "stale"})
"""The verdicts (`hil.analysis.auth_verdicts`) of frames that are skipped: forged or replayed."""


class LogReadError(UsageError):
    """The log cannot be read (missing, unknown format, or not a log at all)."""


@dataclass(frozen=True)
class LogProblem:
    """A line or frame that could not be parsed or was rejected; `where` is e.g. ``line 12``."""

    where: str
    detail: str


@dataclass
class DecodeSummary:
    frames: int = 0
    decoded: int = 0
    corrupt_lines: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    truncated: bool = False
    completeness: Completeness | None = None
    """What the log lacks, by step and alive counter (`hil.analysis.audit`)."""

    @property
    def lost(self) -> int:
        return self.completeness.lost_frames if self.completeness else 0

    @property
    def problems(self) -> int:
        return self.corrupt_lines + sum(self.rejected.values()) + int(self.truncated) + self.lost

    def text(self) -> str:
        parts = [f"{self.frames} frames", f"{self.decoded} decoded"]
        if self.corrupt_lines:
            parts.append(f"{self.corrupt_lines} corrupt lines")
        parts += [f"{n} {reason}" for reason, n in sorted(self.rejected.items())]
        if self.truncated:
            parts.append("file truncated or corrupt")
        text = ", ".join(parts)
        if self.completeness is not None and self.completeness.first_step is not None:
            text += "; " + self.completeness.text()
        return text


def iter_frames(path: str | os.PathLike[str]) -> Iterator[tuple[str, can.Message | LogProblem]]:
    """Yield ``(where, message or problem)`` for each frame of the log at `path`.

    candump ``.log`` files are parsed line by line so that one bad line is reported and skipped;
    other formats are read by `can.LogReader` and a read error ends the file with a problem.
    """
    path = Path(path)
    if not path.is_file():
        raise LogReadError(f"{path}: no such file")
    if path.suffix.lower() == ".log":
        yield from _iter_candump(path)
        return
    if path.suffix.lower() == ".mf4":
        enable_mf4()  # python-can's MF4 reader with asammdf (deferred: `hil.enable_mf4`)
    try:
        reader = can.LogReader(path)
    except ValueError as exc:  # unknown suffix
        raise LogReadError(f"{path}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any reader failing on open is a bad file
        raise LogReadError(f"{path}: cannot open as a CAN log: {exc}") from None
    index = 0
    try:
        for msg in reader:
            index += 1
            yield f"frame {index}", msg
    except Exception as exc:  # noqa: BLE001 - python-can readers raise many kinds on corrupt data
        yield (
            f"after frame {index}",
            LogProblem(f"after frame {index}", f"truncated or corrupt: {exc}"),
        )
        return
    finally:
        reader.stop()
    # BLF's reader stops quietly at a cut; its header knows how long the file should be.
    declared = getattr(reader, "file_size", None)
    if declared and declared > path.stat().st_size:
        yield (
            f"after frame {index}",
            LogProblem(
                f"after frame {index}",
                f"truncated: the header declares {declared} bytes, the file has {path.stat().st_size}",
            ),
        )


_CANDUMP_LINE = re.compile(
    rb"\((\d+\.\d+)\) ([^\s\x00]+) ([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#((?:[0-9A-Fa-f]{2}){0,8})(?: ([RrTt]))?"
)
"""A classic data frame as python-can's candump writer puts it; any other line (CAN FD, remote
or error frames, odd spacing) goes to python-can's own `CanutilsLogReader`."""
_CAN_ID_FLAGS = 0xE0000000  # CAN_EFF/RTR/ERR_FLAG: for python-can's reader to interpret
BINARY_PROBE_BYTES = 1 << 16
"""A file whose first 64 KiB hold NUL bytes and not one candump frame is binary data, not a
log; a log with a NUL byte here and there loses the lines that hold one."""


def _iter_candump(path: Path) -> Iterator[tuple[str, can.Message | LogProblem]]:
    """candump lines one by one, streamed (memory does not grow with the file): a line with
    bad bytes or bad text is one problem, the other lines are decoded; a file that starts with
    NUL bytes and no frame is binary, not a candump log at all. Each frame equals what python-can's
    `CanutilsLogReader` reads from its line (a test checks it), parsed without it."""
    try:
        file = path.open("rb")
    except OSError as exc:
        raise LogReadError(f"{path}: cannot read: {exc.strerror or exc}") from None
    with file:
        if _binary(file.read(BINARY_PROBE_BYTES)):
            raise LogReadError(f"{path}: not a candump log (binary data)")
        file.seek(0)
        fullmatch, message = _CANDUMP_LINE.fullmatch, can.Message
        for number, raw in enumerate(file, start=1):
            line = raw.rstrip(b"\r\n")
            m = fullmatch(line)
            if m is not None:
                stamp, channel, can_id, data, direction = m.groups()
                frame_id = int(can_id, 16)
                if not frame_id & _CAN_ID_FLAGS:
                    name = channel.decode()
                    yield (
                        f"line {number}",
                        message(
                            timestamp=float(stamp),
                            arbitration_id=frame_id,
                            is_extended_id=len(can_id) > 3,
                            channel=int(name) if name.isdigit() else name,
                            dlc=len(data) // 2,
                            data=bytes.fromhex(data.decode()),
                            is_rx=direction is None or direction in b"Rr",
                        ),
                    )
                    continue
            yield from _candump_slow(f"line {number}", raw)


def _binary(probe: bytes) -> bool:
    """NUL bytes and not one whole line of the probe a candump frame."""
    if b"\0" not in probe:
        return False
    lines = probe.split(b"\n")[:-1]  # the last may be cut by the probe
    return not any(_CANDUMP_LINE.fullmatch(line.rstrip(b"\r")) for line in lines)


def _candump_slow(where: str, raw: bytes) -> Iterator[tuple[str, can.Message | LogProblem]]:
    """One line that is not a plain classic frame, read by python-can's `CanutilsLogReader`."""
    nul = raw.find(b"\0")
    if nul >= 0:
        yield where, LogProblem(where, f"a NUL byte at column {nul + 1} in {raw.strip()[:60]!r}")
        return
    try:
        line = raw.decode("ascii")
    except UnicodeDecodeError as exc:
        detail = f"not ASCII text: byte {raw[exc.start]:#04x} at column {exc.start + 1}"
        yield where, LogProblem(where, f"{detail} in {raw.strip()[:60]!r}")
        return
    if not line.strip():
        return
    try:
        messages = list(CanutilsLogReader(io.StringIO(line)))
    except Exception as exc:  # noqa: BLE001 - the reader raises ValueError/IndexError on garbage
        yield where, LogProblem(where, f"cannot parse {line.strip()[:60]!r}: {exc}")
        return
    for msg in messages:
        yield where, msg


def decode_log(
    path: str | os.PathLike[str],
    protocol: Protocol,
    *,
    messages: Iterable[str] | None = None,
    on_frame: Callable[[str, Decoded], None] | None = None,
    on_problem: Callable[[LogProblem], None] | None = None,
    audit: LogAudit | None = None,
    verdicts: Sequence[str] | None = None,
    summary: DecodeSummary | None = None,
) -> DecodeSummary:
    """Decode every frame of a log; call `on_frame` for good frames and `on_problem` for bad ones.

    `messages` restricts the output to these message names (all are still checked). Every
    well-formed frame (a counter out of sequence included: it is in the log) goes to `audit`
    (default: a `LogAudit` with the first tick as the first step), whose result is the
    summary's `completeness`. `verdicts` (`hil.analysis.auth_verdicts`, one per frame): a forged or replayed
    frame (failed MAC, stale) is counted by its verdict and goes nowhere else. Raises
    `LogReadError` if the file holds no readable frame at all.
    """
    audit = audit if audit is not None else LogAudit(protocol)
    wanted = set(messages) if messages else None
    receiver = Receiver(protocol, protocol.specs, resync_frames=2)  # a log may hold a restart
    summary = summary if summary is not None else DecodeSummary()
    readable = False
    for where, item in iter_frames(path):
        if isinstance(item, LogProblem):
            if item.where.startswith("after frame"):
                summary.truncated = True
            else:
                summary.corrupt_lines += 1
            if on_problem:
                on_problem(item)
            continue
        readable = True
        summary.frames += 1
        if verdicts is not None and summary.frames <= len(verdicts):
            verdict = verdicts[summary.frames - 1]
            if verdict in FORGED:
                summary.rejected[verdict] += 1
                if on_problem:
                    on_problem(LogProblem(where, f"0x{item.arbitration_id:03X}: {verdict}"))
                continue
        decoded = receiver.accept(item)
        if decoded is None:
            error = receiver.last_error
            reason = error.reason.value if error else "unknown"
            summary.rejected[reason] += 1
            if error is not None and error.reason is RejectReason.COUNTER_SEQUENCE:
                _audit_raw(audit, protocol, item)
            if on_problem:
                on_problem(LogProblem(where, str(error)))
            continue
        summary.decoded += 1
        audit.add(decoded.frame_id, bytes(item.data), decoded.counter)
        if on_frame and (wanted is None or decoded.name in wanted):
            on_frame(where, decoded)
    if not readable:
        raise LogReadError(f"{path}: no readable CAN frame (empty, garbage or wrong format)")
    summary.completeness = audit.finish()
    return summary


def _audit_raw(audit: LogAudit, protocol: Protocol, msg: can.Message) -> None:
    """A frame rejected for its counter only is still a frame the log holds."""
    try:
        decoded = protocol.decode(msg.arbitration_id, bytes(msg.data))
    except FrameError:
        return
    audit.add(decoded.frame_id, bytes(msg.data), decoded.counter)


class FrameFormatter:
    """Writes decoded frames as an aligned table, CSV (one row per signal) or JSON lines."""

    def __init__(self, protocol: Protocol, fmt: str, out: TextIO) -> None:
        if fmt not in ("table", "csv", "jsonl"):
            raise ValueError(f"unknown format {fmt!r} (table, csv or jsonl)")
        self.protocol = protocol
        self.fmt = fmt
        self.out = out
        self.t0: float | None = None
        self._csv = csv.writer(out) if fmt == "csv" else None
        if self._csv:
            self._csv.writerow(
                ["timestamp", "t_s", "id", "message", "signal", "value", "unit", "choice"]
            )

    def __call__(self, where: str, frame: Decoded) -> None:
        if self.t0 is None:
            self.t0 = frame.timestamp
        t_rel = frame.timestamp - self.t0
        message = self.protocol.database.get_message_by_frame_id(frame.frame_id)
        signals = frame.signals
        rows: list[tuple[str, int | float, str, str]] = []
        if frame.counter is not None:  # checked with the CRC; shown, the CRC itself is not
            rows.append((COUNTER_SIGNAL, frame.counter, "", ""))
        for name, value in signals.items():
            sig = message.get_signal_by_name(name)
            choice = str(sig.choices[int(value)]) if sig.choices and value in sig.choices else ""
            rows.append((name, value, sig.unit or "", choice))
        if self.fmt == "table":
            text = "  ".join(
                f"{name}={choice or _num(value)}{(' ' + unit) if unit and not choice else ''}"
                for name, value, unit, choice in rows
            )
            self.out.write(f"{t_rel:12.6f}  0x{frame.frame_id:03X}  {frame.name:<20} {text}\n")
        elif self._csv:
            for name, value, unit, choice in rows:
                self._csv.writerow(
                    [
                        f"{frame.timestamp:.6f}",
                        f"{t_rel:.6f}",
                        f"0x{frame.frame_id:03X}",
                        frame.name,
                        name,
                        _num(value),
                        unit,
                        choice,
                    ]
                )
        else:
            record = {
                "timestamp": frame.timestamp,
                "t_s": round(t_rel, 6),
                "id": frame.frame_id,
                "message": frame.name,
                "signals": {name: value for name, value, _, _ in rows},
            }
            choices = {name: choice for name, _, _, choice in rows if choice}
            if choices:
                record["choices"] = choices
            self.out.write(json.dumps(record) + "\n")


def _num(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)
