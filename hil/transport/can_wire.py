"""Classic CAN's timing on the wire: the bits of a frame, and a bus that arbitrates by id.

The rig's own buses (host-local udp, in-process) deliver at once and in sending order. A real
500 kbit/s bus does not: a frame occupies the wire for its bits, bit stuffing included, and
when the wire comes free the lowest id of the frames waiting wins the arbitration. This module
is that model, closed-form where it can be (for a second implementation to follow):

- `frame_bits`: the exact bits of one data or remote frame (ISO 11898-1): SOF, the arbitration
  and control fields, the data, the CRC-15 (computed), each stuffed (a complement bit after
  five equal bits, from SOF to the end of the CRC sequence), then the fixed tail (CRC delimiter,
  ACK slot and delimiter, 7 EOF bits) and the 3 bits of intermission;
- `worst_case_bits`: the largest a frame of that length can take (47 + 8 n + (34 + 8 n - 1) // 4
  for 11-bit ids, 67 + 8 n + (54 + 8 n - 1) // 4 for 29-bit ones), the count the docs' bus
  load uses;
- `Wire`: frames offered at times of their own are sent one at a time in the order the bus
  arbitrates, each delivered at the end of its bits. Each sender hands its frames to one
  transmit queue that sends them in the order given (a SocketCAN interface's queue: a node's
  frames never overtake each other, so a crypto PDU follows its message); when the wire comes
  free the heads of the senders' queues arbitrate, the lowest id wins, and a frame already on
  the wire finishes. A queue holds at most `tx_queue_frames` frames: one offered to a full
  queue is lost (counted), as SocketCAN's ENOBUFS. An error frame takes the wire as soon as it
  is free, for `ERROR_FRAME_BITS`. `Wire.offer` and `Wire.advance` run it step by step (a
  run's ports); `Wire.send` runs a whole list of offers. `Wire.stats` gives the busy time (the
  frames' own bits and their worst case) and, per message, the latency (from offer to
  delivery, 1 us resolution) and the frames lost.
"""

from __future__ import annotations

import heapq
from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

__all__ = ["ERROR_FRAME_BITS", "Offer", "Wire", "WireStats", "frame_bits", "worst_case_bits"]

CRC15_POLY = 0x4599
TAIL_BITS = 1 + 2 + 7 + 3  # CRC delimiter, ACK slot and delimiter, EOF, intermission
ERROR_FRAME_BITS = 6 + 6 + 8 + 3
"""An error frame: the error flag, the other nodes' flags on top of it (at most 6 more), the
error delimiter and the intermission."""


def crc15(bits: Iterable[int]) -> int:
    """CAN's CRC-15 over a bit sequence (SOF to the end of the data field)."""
    crc = 0
    for bit in bits:
        top = ((crc >> 14) & 1) ^ bit
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= CRC15_POLY
    return crc


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def _stuffed(bits: list[int]) -> int:
    """How many stuff bits the transmitter inserts into `bits`."""
    stuff, run, last = 0, 0, None
    for bit in bits:
        if bit == last:
            run += 1
        else:
            run, last = 1, bit
        if run == 5:  # a complement bit follows, and starts a run of its own
            stuff += 1
            last, run = 1 - bit, 1
    return stuff


@lru_cache(maxsize=8192)
def frame_bits(
    frame_id: int, data: bytes = b"", *, extended: bool = False, remote: bool = False
) -> int:
    """The bits a classic CAN data (or remote) frame occupies the wire for, intermission included."""
    dlc = len(data)
    if dlc > 8:
        raise ValueError(f"a classic frame has at most 8 bytes, got {dlc}")
    if extended:
        head = [0, *_bits(frame_id >> 18, 11), 1, 1, *_bits(frame_id & 0x3FFFF, 18)]
        head += [int(remote), 0, 0]  # RTR, r1, r0
    else:
        head = [0, *_bits(frame_id, 11), int(remote), 0, 0]  # SOF, id, RTR, IDE, r0
    body = head + _bits(dlc, 4)
    if not remote:
        for byte in data:
            body += _bits(byte, 8)
    body += _bits(crc15(body), 15)
    return len(body) + _stuffed(body) + TAIL_BITS


def worst_case_bits(dlc: int, *, extended: bool = False) -> int:
    """The most bits a frame of `dlc` data bytes can take (every stuff bit it could need)."""
    if extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


@dataclass(frozen=True, order=True)
class Offer:
    """A frame its sender hands to its controller at `t_s`: `name` for the statistics,
    `sender` its transmit queue ("": a queue of its own), `item` what the caller gets back."""

    t_s: float
    frame_id: int
    data: bytes = b""
    name: str = ""
    extended: bool = False
    sender: str = ""
    error: bool = False
    item: Any = field(default=None, compare=False)


@dataclass
class WireStats:
    """What the wire did: its busy time (the frames' bits, and each at its worst case), and per
    message the latencies [us] (a count per value: bounded by the spread, not the run's length)
    and the frames lost at a full transmit queue."""

    bitrate: int
    busy_s: float = 0.0
    busy_worst_s: float = 0.0
    span_s: float = 0.0
    latency_us: dict[str, Counter[int]] = field(default_factory=dict)
    lost: Counter[str] = field(default_factory=Counter)

    @property
    def load(self) -> float:
        """The share of `span_s` the wire was busy."""
        return self.busy_s / self.span_s if self.span_s > 0 else 0.0

    def figures(self, label: str, span_s: float) -> dict[str, Any]:
        """The wire's figures over `span_s` (``wire.json``): bus load with the frames' own
        stuffing and at the worst case [%], per message the frames, latency and frames lost."""
        messages: dict[str, dict[str, Any]] = dict(self.latency_summary())
        for name, row in messages.items():
            row["lost"] = self.lost.get(name, 0)
        for name, n in self.lost.items():
            messages.setdefault(name, {"frames": 0, "lost": n})
        return {
            "wire": label,
            "bitrate_bps": self.bitrate,
            "duration_s": round(span_s, 6),
            "bus_load_pct": round(100.0 * self.busy_s / span_s, 2),
            "bus_load_worst_case_pct": round(100.0 * self.busy_worst_s / span_s, 2),
            "frames": sum(r["frames"] for r in messages.values()),
            "lost": sum(self.lost.values()),
            "messages": messages,
        }

    def latency_summary(self) -> dict[str, dict[str, float]]:
        """Frames and p50, p99 and max latency [ms] per message."""
        out = {}
        for name, counts in sorted(self.latency_us.items()):
            values = sorted(counts)
            total = sum(counts.values())
            out[name] = {
                "frames": total,
                "p50_ms": _percentile(values, counts, total, 0.50) / 1e3,
                "p99_ms": _percentile(values, counts, total, 0.99) / 1e3,
                "max_ms": values[-1] / 1e3,
            }
        return out


def _percentile(values: list[int], counts: Counter[int], total: int, q: float) -> float:
    """The smallest value with at least `q` of the samples at or below it."""
    need, seen = q * total, 0
    for v in values:
        seen += counts[v]
        if seen >= need - 1e-9:
            return float(v)
    return float(values[-1])


class Wire:
    """A classic CAN bus at `bitrate` (see the module docstring)."""

    def __init__(
        self,
        bitrate: int = 500_000,
        *,
        worst_case: bool = False,
        tx_queue_frames: int = 0,
        worst_case_ids: frozenset[int] = frozenset(),
    ) -> None:
        """`worst_case`: every frame takes `worst_case_bits` (the docs' bound), not its own,
        `worst_case_ids` the frames of these ids; `tx_queue_frames`: each sender's queue (0:
        unbounded)."""
        if bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {bitrate}")
        self.bitrate = bitrate
        self.worst_case = worst_case
        self.worst_case_ids = worst_case_ids
        self.tx_queue_frames = tx_queue_frames
        self.stats = WireStats(bitrate)
        self.on_lost: Any = None
        """Called with each offer lost at a full queue, if set."""
        self.now = 0.0
        """The wire is free from this time on."""
        self._pending: list[tuple[float, int, Offer]] = []
        self._queues: dict[Any, deque[tuple[int, Offer]]] = {}
        self._seq = 0

    def bits(self, offer: Offer) -> int:
        if offer.error:
            return ERROR_FRAME_BITS
        if self.worst_case or offer.frame_id in self.worst_case_ids:
            return worst_case_bits(len(offer.data), extended=offer.extended)
        return frame_bits(offer.frame_id, offer.data, extended=offer.extended)

    def offer(self, offer: Offer) -> None:
        """Hand `offer` to its sender's queue at its time (taken when the wire gets there; a
        time the wire has passed counts as now)."""
        self._seq += 1
        heapq.heappush(self._pending, (offer.t_s, self._seq, offer))

    def advance(self, until_s: float) -> list[tuple[float, Offer]]:
        """Send what starts before `until_s` (every offer before it must be in): (delivery
        time, offer) in order; a frame that starts before `until_s` may end after it."""
        out: list[tuple[float, Offer]] = []
        while True:
            self._admit()
            head = self._head()
            if head is None:
                if not self._pending or self._pending[0][0] >= until_s:
                    return out
                self.now = max(self.now, self._pending[0][0])
                continue
            if self.now >= until_s:
                return out
            out.append(self._transmit(head))

    def drain(self) -> list[tuple[float, Offer]]:
        """Send everything offered."""
        return self.advance(float("inf"))

    def send(
        self, offers: Iterable[Offer], span_s: float | None = None
    ) -> list[tuple[float, Offer]]:
        """Offer all of `offers` and send them; `span_s`: the time the load is counted over
        (default: from the first offer to the last delivery)."""
        offers = list(offers)
        start = min((o.t_s for o in offers), default=0.0)
        self.now = max(self.now, start)
        for o in offers:
            self.offer(o)
        out = self.drain()
        self.stats.span_s += span_s if span_s is not None else max(0.0, self.now - start)
        return out

    def _admit(self) -> None:
        """Move the offers due by now into their senders' queues (a full queue loses them)."""
        pending, limit = self._pending, self.tx_queue_frames
        while pending and pending[0][0] <= self.now:
            _, seq, offer = heapq.heappop(pending)
            key = offer.sender or ("", seq)
            queue = self._queues.setdefault(key, deque())
            if limit and len(queue) >= limit:
                self.stats.lost[offer.name] += 1
                if self.on_lost is not None:
                    self.on_lost(offer)
                continue
            queue.append((seq, offer))

    def _head(self) -> Any:
        """The sender whose queue's head wins the arbitration (an error frame first)."""
        best, best_key = None, None
        for sender, queue in self._queues.items():
            if not queue:
                continue
            seq, offer = queue[0]
            key = (-1 if offer.error else offer.frame_id, seq)
            if best_key is None or key < best_key:
                best, best_key = sender, key
        return best

    def _transmit(self, sender: Any) -> tuple[float, Offer]:
        queue = self._queues[sender]
        offer = queue.popleft()[1]
        if not queue and not isinstance(sender, str):
            del self._queues[sender]
        took = self.bits(offer) / self.bitrate
        self.now += took
        stats = self.stats
        stats.busy_s += took
        worst = (
            ERROR_FRAME_BITS
            if offer.error
            else worst_case_bits(len(offer.data), extended=offer.extended)
        )
        stats.busy_worst_s += worst / self.bitrate
        latency = stats.latency_us.get(offer.name)
        if latency is None:
            latency = stats.latency_us[offer.name] = Counter()
        latency[max(0, round((self.now - offer.t_s) * 1e6))] += 1
        return self.now, offer
