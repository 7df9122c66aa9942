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
  arbitrates (lowest id first among those waiting when the wire comes free, a frame already
  on the wire finishes), each delivered at the end of its bits; `Wire.stats` gives the bus load
  and the latency (from offer to delivery) per message.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Offer", "Wire", "WireStats", "frame_bits", "worst_case_bits"]

CRC15_POLY = 0x4599
TAIL_BITS = 1 + 2 + 7 + 3  # CRC delimiter, ACK slot and delimiter, EOF, intermission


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
    """A frame the sender hands to its controller at `t_s` (a name for the statistics)."""

    t_s: float
    frame_id: int
    data: bytes = b""
    name: str = ""
    extended: bool = False


@dataclass
class WireStats:
    """What the wire did: bits sent over the time it ran, latency per message name."""

    bitrate: int
    busy_s: float = 0.0
    span_s: float = 0.0
    latency_s: dict[str, list[float]] = field(default_factory=dict)

    @property
    def load(self) -> float:
        """The share of the time the wire was busy."""
        return self.busy_s / self.span_s if self.span_s > 0 else 0.0

    def latency_summary(self) -> dict[str, dict[str, float]]:
        """p50, p99 and max latency [ms] per message."""
        out = {}
        for name, values in sorted(self.latency_s.items()):
            ms = np.asarray(values) * 1e3
            out[name] = {
                "p50_ms": float(np.percentile(ms, 50)),
                "p99_ms": float(np.percentile(ms, 99)),
                "max_ms": float(ms.max()),
            }
        return out


class Wire:
    """A classic CAN bus at `bitrate`: `send(offers)` returns (delivery time, offer) in order."""

    def __init__(self, bitrate: int = 500_000, *, worst_case: bool = False) -> None:
        """`worst_case`: every frame takes `worst_case_bits` (the docs' bound), not its own."""
        if bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {bitrate}")
        self.bitrate = bitrate
        self.worst_case = worst_case
        self.stats = WireStats(bitrate)

    def bits(self, offer: Offer) -> int:
        if self.worst_case:
            return worst_case_bits(len(offer.data), extended=offer.extended)
        return frame_bits(offer.frame_id, offer.data, extended=offer.extended)

    def send(
        self, offers: Iterable[Offer], span_s: float | None = None
    ) -> list[tuple[float, Offer]]:
        """Arbitrate `offers` (any order): while frames wait, the lowest id goes next; the wire
        is idle until the next offer otherwise. `span_s`: the time the load is counted over
        (default: from the first offer to the last delivery)."""
        pending = sorted(offers)
        waiting: list[tuple[int, float, int, Offer]] = []
        out: list[tuple[float, Offer]] = []
        now, i, seq = (pending[0].t_s if pending else 0.0), 0, 0
        start = now
        while i < len(pending) or waiting:
            while i < len(pending) and pending[i].t_s <= now:
                offer = pending[i]
                heapq.heappush(waiting, (offer.frame_id, offer.t_s, seq, offer))
                i, seq = i + 1, seq + 1
            if not waiting:
                now = pending[i].t_s
                continue
            offer = heapq.heappop(waiting)[3]
            took = self.bits(offer) / self.bitrate
            now += took
            self.stats.busy_s += took
            self.stats.latency_s.setdefault(offer.name, []).append(now - offer.t_s)
            out.append((now, offer))
        self.stats.span_s += span_s if span_s is not None else max(0.0, now - start)
        return out
