"""Faults of a sender's stack (`SenderFaults`, the hook of `hil.protocol.Sender`), as CANoe's
interaction layer injects them: ``stuck_signal`` replaces a signal's value and
``freeze_counter`` the alive counter before the frame is encoded, ``corrupt_crc`` spoils the
CRC after the E2E protection (a `rate` makes it random, seeded). All act before any
authentication, so the frame stays authentic and the receivers' E2E and range checks decide.
The sender's own counter goes on while a counter is frozen (a frozen counter is a failure of
the frame, not of the counting), so the frames after the fault jump.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from typing import Any

from firmware_sim.timebase import STEP_S
from hil.faults.plan import FaultPlan
from hil.faults.record import FaultLog
from hil.faults.spec import FaultSpec
from hil.protocol.codec import MessageCodec


class SenderFaults:
    """The sender-side faults of one node; `now_s` gives its time (step time in lockstep). A
    `hil.protocol.sender.SenderHook`."""

    def __init__(
        self, specs: list[FaultSpec], plan: FaultPlan, now_s: Callable[[], float], log: FaultLog
    ) -> None:
        self.now_s = now_s
        self.log = log
        self._by_message: dict[str, list[tuple[FaultSpec, random.Random, int | None]]] = {}
        """Per message its faults, their random draws and a stuck signal's field index."""
        self._frozen: dict[str, int] = {}
        for s in specs:
            name = s.message or str(s.signal).partition(".")[0]
            extra: int | None = None
            if s.kind == "stuck_signal":
                extra = plan.protocol.codec(name).signal_names.index(
                    str(s.signal).partition(".")[2]
                )
            rng = random.Random(s.seed_for(plan.run_seed))
            self._by_message.setdefault(name, []).append((s, rng, extra))

    def before_encode(
        self, codec: MessageCodec, values: Sequence[Any], counter: int
    ) -> tuple[Sequence[Any], int]:
        faults = self._by_message.get(codec.spec.name)
        if not faults:
            return values, counter
        t = self.now_s()
        for spec, _rng, index in faults:
            if not spec.active(t):
                if self._frozen.pop(spec.text, None) is not None:  # the counter jumps: rejected
                    self._note(spec, t, "counter", counter, codec.spec.name)
                continue
            if spec.kind == "stuck_signal":
                assert index is not None  # a stuck signal's (`__init__`)
                stuck = list(values)
                stuck[index] = (
                    type(stuck[index])(spec.value) if _castable(stuck[index]) else spec.value
                )
                values = stuck
                self._note(spec, t, "value", spec.value, None)
            elif spec.kind == "freeze_counter":
                counter = self._frozen.setdefault(spec.text, counter)
                self._note(spec, t, "counter", counter, codec.spec.name)
        return values, counter

    def after_e2e(self, codec: MessageCodec, data: bytearray) -> bytearray:
        faults = self._by_message.get(codec.spec.name)
        if not faults:
            return data
        t = self.now_s()
        for spec, rng, _ in faults:
            if spec.kind != "corrupt_crc" or not spec.active(t):
                continue
            if spec.rate is not None and rng.random() >= spec.rate:
                continue
            data = bytearray(data)
            data[0] ^= 0xFF  # byte 0 is the CRC of E2E profile 1
            self._note(spec, t, "crc", data[0], codec.spec.name)
        return data

    def _note(self, spec: FaultSpec, t: float, what: str, value: Any, gap: str | None) -> None:
        """One event; `gap`: the frame is spoiled (receivers and the log audit reject it)."""
        self.log.add(spec, int(round(t / STEP_S)), t, None, gap=gap, **{what: value})


def _castable(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)
