"""Attacks from outside the rig's nodes (`Attackers`): frames on the wire that no node of the
rig sent, built without any key.

``spoof`` sends a message with the given signals at `rate_hz` (default: the message's cycle);
its E2E protection is computed as anyone can (CRC and counter are no secret), with its own
alive counter; with authentication on, its MAC is missing and the receivers reject it.
``replay`` sends a recorded log's frames of a message again, in order, at `rate_hz` (default
the message's cycle), cycling; with authentication on they fail their MAC (another run's key
or epoch) or their freshness (a counter used up), and a receiver takes none. ``flood`` sends zero frames of an id (`dlc` bytes, default 8) at
`rate_hz` (default 1 kHz), ``error_frames`` error frames at `rate_hz`. Times and rates are the
run's (simulated in ``hil sim`` and lockstep: a 1 kHz spoof is 10 frames per 10 ms step): the
frames of step k enter every port right after the tick of step k (`hil.faults.delivery`).
Every port builds the same frames; the recorder's port writes them to the fault record.
"""

from __future__ import annotations

import math

import can

from firmware_sim.timebase import STEP_S
from hil.faults.plan import ATTACK, FaultPlan
from hil.faults.record import FaultLog
from hil.faults.spec import FaultSpec
from hil.protocol import Protocol, Sender

DEFAULT_FLOOD_HZ = 1000.0


def frames_in_step(rate_hz: float, step: int) -> int:
    """How many frames a source at `rate_hz` sends in step `step` (no drift over the run)."""
    per_step = rate_hz * STEP_S
    return math.floor((step + 1) * per_step + 1e-9) - math.floor(step * per_step + 1e-9)


class _Source:
    def __init__(self, spec: FaultSpec, plan: FaultPlan) -> None:
        self.spec = spec
        self.protocol = plan.protocol
        cycle = None
        if spec.message is not None:
            cycle = self.protocol.spec(spec.message).cycle_time_s
        default = (
            DEFAULT_FLOOD_HZ if spec.kind in ("flood", "error_frames") else 1.0 / (cycle or STEP_S)
        )
        self.rate_hz = spec.rate_hz or default
        self._sender = Sender(self.protocol)  # the attacker's own: no key of any node
        self._replay: list[bytes] = _recorded(spec) if spec.kind == "replay" else []
        self._n = 0

    def frame(self) -> can.Message:
        spec = self.spec
        if spec.kind == "spoof":
            return self._sender.message(
                str(spec.message), _signals(self.protocol, spec), saturate=True
            )
        if spec.kind == "replay":
            data = self._replay[self._n % len(self._replay)]
            self._n += 1
            fid = self.protocol.spec(str(spec.message)).frame_id
            return can.Message(arbitration_id=fid, data=data, is_extended_id=False)
        if spec.kind == "flood":
            assert spec.id is not None  # a flood's id is required
            return can.Message(
                arbitration_id=int(spec.id),
                data=bytes(spec.dlc if spec.dlc is not None else 8),
                is_extended_id=False,
            )
        return can.Message(is_error_frame=True, arbitration_id=0, data=b"")


def _signals(protocol: Protocol, spec: FaultSpec) -> dict[str, float]:
    codec = protocol.codec(str(spec.message))
    values = {
        s.signal: min(max(0.0, s.minimum), s.maximum)
        for s in codec.layouts
        if s.signal not in ("CRC", "AliveCounter")
    }
    for item in str(spec.signals).split(";"):
        name, _, value = item.partition("=")
        values[name.strip()] = float(value)
    return values


def _recorded(spec: FaultSpec) -> list[bytes]:
    from hil.protocol import Protocol  # noqa: PLC0415

    fid = Protocol.shared().spec(str(spec.message)).frame_id
    from hil.faults.checks import replay_frames  # noqa: PLC0415
    from hil.faults.spec import FaultError  # noqa: PLC0415

    frames = [
        bytes(m.data)
        for m in replay_frames(spec)
        if m.arbitration_id == fid and not m.is_error_frame
    ]
    if not frames:
        raise FaultError(f"replay: log={spec.log!r} holds no frame of {spec.message}")
    return frames


class Attackers:
    """The attack frames of each step (the same at every port)."""

    def __init__(self, specs: list[FaultSpec], plan: FaultPlan, log: FaultLog | None) -> None:
        self._sources = [_Source(s, plan) for s in specs]
        self._log = log
        self._cache: tuple[int, list[tuple[float, int, can.Message]]] = (-1, [])

    @classmethod
    def of(cls, plan: FaultPlan, log: FaultLog | None) -> Attackers | None:
        specs = plan.of(ATTACK)
        return cls(specs, plan, log) if specs else None

    def frames(self, step: int) -> list[can.Message]:
        return [frame for _, _, frame in self.timed(step)]

    def timed(self, step: int) -> list[tuple[float, int, can.Message]]:
        """Step `step`'s frames with their time on a wire (the source's n-th frame at n / rate)
        and their source's index."""
        if self._cache[0] == step:
            return self._cache[1]
        out: list[tuple[float, int, can.Message]] = []
        t = step * STEP_S
        for index, source in enumerate(self._sources):
            if not source.spec.active(t):
                continue
            first = math.floor(step * source.rate_hz * STEP_S + 1e-9)
            for i in range(frames_in_step(source.rate_hz, step)):
                frame = source.frame()
                frame.timestamp = t + 5e-4 + len(out) * 1e-6
                out.append((max(t, (first + i) / source.rate_hz), index, frame))
                if self._log is not None:
                    self._log.add(source.spec, step, t, frame)
        self._cache = (step, out)
        return out
