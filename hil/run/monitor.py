"""Live bus tools: `monitor` (check, decode, record) and `selftest` (two processes exchange the protocol)."""

from __future__ import annotations

import multiprocessing
import os
import queue
import time
import typing
from dataclasses import dataclass
from typing import TextIO

from hil.analysis.audit import Completeness, LogAudit
from hil.analysis.decode import FrameFormatter
from hil.protocol import Protocol, Receiver, ReceiverStats, Sender
from hil.protocol.secoc_layout import SECOC_SIGNALS
from hil.run.logfile import Recorder
from hil.transport.spec import BusSpec, open_bus, require_shared_bus


def stats_text(stats: ReceiverStats, lost: int | None = None) -> str:
    """Accepted, rejected and lost frames; `lost` replaces the receiver's own count (a 4-bit
    counter difference, which a long gap wraps) when the steps gave a better one."""
    lost = stats.lost if lost is None else lost
    parts = [f"{stats.accepted} accepted", f"{stats.rejected_total} rejected", f"{lost} lost"]
    parts += [f"{n} {reason.value}" for reason, n in sorted(stats.rejected.items())]
    return ", ".join(parts)


@dataclass
class MonitorStats:
    frames: int
    receiver: ReceiverStats
    completeness: Completeness | None = None
    """Frames and steps missing, by HIL_Tick and the alive counters (`hil.analysis.audit`)."""

    @property
    def rejected_total(self) -> int:
        return self.receiver.rejected_total

    @property
    def lost(self) -> int:
        return self.completeness.lost_frames if self.completeness else 0

    def text(self) -> str:
        completeness = self.completeness
        stepped = completeness is not None and completeness.first_step is not None
        text = f"{self.frames} frames: {stats_text(self.receiver, self.lost if stepped else None)}"
        if stepped and completeness is not None:
            text += "; " + completeness.text()
        return text


class _Flag(typing.Protocol):
    """An event flag (`threading.Event`, `multiprocessing.Event`)."""

    def set(self) -> None: ...


def monitor(
    spec: BusSpec,
    protocol: Protocol,
    *,
    duration_s: float | None = None,
    max_frames: int | None = None,
    log_path: str | os.PathLike[str] | None = None,
    messages: list[str] | None = None,
    out: TextIO | None = None,
    ready: _Flag | None = None,
) -> MonitorStats:
    """Receive, check and print frames until `duration_s` or `max_frames` (or Ctrl-C)."""
    receiver = Receiver(protocol, protocol.specs)
    audit = LogAudit(protocol)
    formatter = FrameFormatter(protocol, "table", out) if out is not None else None
    wanted = set(messages) if messages else None
    frames = 0
    # The writer first: opening it may import a large library (asammdf for MF4, a second or
    # more), during which the bus would queue frames unread.
    recorder = Recorder(log_path) if log_path else None
    try:
        bus = open_bus(spec)
    except BaseException:
        if recorder:
            recorder.stop()
        raise
    try:
        if ready is not None:
            ready.set()
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while max_frames is None or frames < max_frames:
            timeout = 0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic()))
            if deadline is not None and timeout == 0.0:
                break
            msg = bus.recv(timeout)
            if msg is None:
                continue
            frames += 1
            if recorder:
                recorder.on_message_received(msg)
            decoded = receiver.accept(msg)
            if decoded is not None:
                audit.add(decoded.frame_id, bytes(msg.data), decoded.counter)
            if decoded is not None and formatter and (wanted is None or decoded.name in wanted):
                formatter("", decoded)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
        if recorder:
            recorder.stop()
    return MonitorStats(frames, receiver.stats, audit.finish())


def example_signals(protocol: Protocol, name: str, k: int) -> dict[str, float]:
    """Valid values for every signal of `name`, different for each cycle `k` (exact on the raw grid)."""
    message = protocol.database.get_message_by_name(name)
    values: dict[str, float] = {}
    for i, sig in enumerate(message.signals):
        if sig.name in ("CRC", "AliveCounter") or sig.name in SECOC_SIGNALS:
            continue
        assert sig.minimum is not None and sig.maximum is not None  # checked at the DBC's load
        raw_lo = round((sig.minimum - sig.offset) / sig.scale)
        raw_hi = round((sig.maximum - sig.offset) / sig.scale)
        raw = raw_lo + (k * 7919 + i * 104729) % (raw_hi - raw_lo + 1)
        value = raw * sig.scale + sig.offset
        values[sig.name] = int(value) if sig.is_float is False and sig.scale == 1 else value
    return values


@dataclass
class SelftestResult:
    sent: int
    received: int
    stats: ReceiverStats
    log_path: str | None

    @property
    def ok(self) -> bool:
        return (
            self.received == self.sent and self.stats.rejected_total == 0 and self.stats.lost == 0
        )

    def text(self) -> str:
        verdict = "PASS" if self.ok else "FAIL"
        where = f"; log {self.log_path}" if self.log_path else ""
        return f"selftest {verdict}: sent {self.sent}, received {self.received}: {stats_text(self.stats)}{where}"


def _receiver_process(spec, dbc_path, expected, log_path, ready, results) -> None:  # noqa: ANN001
    protocol = Protocol(dbc_path)
    stats = monitor(
        spec, protocol, duration_s=30.0, max_frames=expected, log_path=log_path, ready=ready
    )
    results.put((stats.frames, stats.receiver))


def selftest(
    spec: BusSpec, protocol: Protocol, *, cycles: int = 20, log_path: str | None = None
) -> SelftestResult:
    """Send `cycles` of the whole message set to a receiver in another process and compare."""
    require_shared_bus(spec, "the selftest (its receiver is another process)")
    names = list(protocol.specs)
    expected = cycles * len(names)
    ctx = multiprocessing.get_context("spawn")
    ready, results = ctx.Event(), ctx.Queue()
    child = ctx.Process(
        target=_receiver_process,
        args=(spec, str(protocol.dbc_path), expected, log_path, ready, results),
        daemon=True,
    )
    child.start()
    try:
        if not ready.wait(30.0):
            raise RuntimeError("selftest: the receiving process did not open the bus within 30 s")
        sender = Sender(protocol)
        bus = open_bus(spec)
        try:
            for k in range(cycles):
                for name in names:
                    bus.send(sender.message(name, example_signals(protocol, name, k)))
                time.sleep(0.01)
        finally:
            bus.shutdown()
        deadline = time.monotonic() + 35.0
        while True:
            try:
                received, stats = results.get(timeout=0.5)
                break
            except queue.Empty:
                if not child.is_alive() or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"selftest: the receiving process ended without a result (exit code {child.exitcode})"
                    ) from None
    finally:
        child.join(5.0)
        if child.is_alive():
            child.terminate()
            child.join(5.0)
    return SelftestResult(expected, received, stats, log_path)
