"""Faults in the plant: its sensors and the throwout actuator (`FaultyPlant`, wrapping the plant
node's adapter).

``sensor``: ``lost`` (the sensor gives no reading: the frame that carries only it,
PLANT_Crank, is not sent), ``offset`` (the reading plus `value`, in the sensor's unit) or
``stuck`` (the reading at the fault's start, or `value`). ``actuator``: ``stuck`` (the bearing
stops where it is, or moves to `value` mm and stays: it no longer follows the TCU) or ``slow``
(its time constant times `value`, its rate limit divided by it). Faults act in the plant's
step at the time of that step; sensor faults on the readings after the noise.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from hil.adapters.base import Adapter, Frames, Inbox, StepContext
from hil.faults.record import FaultLog
from hil.faults.spec import SENSORS, FaultSpec
from hil.plant.actuator import ActuatorLag


class _StuckActuator:
    """An actuator that no longer follows its command: frozen, or driven to `position_mm`."""

    def __init__(self, lag: ActuatorLag, position_mm: float | None) -> None:
        self._lag = lag
        self._position_mm = position_mm

    def step(self, position_mm: float, command_mm: float) -> float:  # noqa: ARG002
        if self._position_mm is None:
            return position_mm
        return self._lag.step(position_mm, self._position_mm)


def _slow(lag: ActuatorLag, factor: float, step_s: float) -> ActuatorLag:
    slow = ActuatorLag.__new__(ActuatorLag)
    slow.lo, slow.hi = lag.lo, lag.hi
    tau = -step_s / math.log1p(-lag.alpha) if lag.alpha < 1.0 else 0.0
    slow.alpha = -math.expm1(-step_s / (tau * factor)) if tau > 0 else 1.0 / factor
    slow.max_move = lag.max_move / factor
    return slow


class FaultyPlant:
    """The plant adapter with its sensor and actuator faults; everything else is the adapter's."""

    def __init__(self, adapter: Adapter, specs: list[FaultSpec], log: FaultLog) -> None:
        self._adapter = adapter
        self._specs = specs
        self._log = log
        plant = adapter.plant  # type: ignore[attr-defined]
        self._plant = plant
        self._normal = plant.actuator
        self._step_s = plant.params.step_s
        self._stuck_at: dict[str, float] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._adapter, name)

    def step(self, inbox: Inbox, ctx: StepContext) -> Frames:
        t = ctx.time_s
        self._plant.actuator = self._actuator_at(t, ctx.step_index)
        frames = self._adapter.step(inbox, ctx)
        for spec in self._specs:
            if spec.kind == "sensor" and spec.active(t):
                frames = self._sensor(spec, frames, t, ctx.step_index)
        return frames

    def _actuator_at(self, t: float, step: int) -> Any:
        for spec in self._specs:
            if spec.kind == "actuator" and spec.active(t):
                self._log.add(spec, step, t, None, mode=spec.mode)
                if spec.mode == "slow":
                    return _slow(self._normal, float(spec.value), self._step_s)
                return _StuckActuator(self._normal, spec.value)
        return self._normal

    def _sensor(self, spec: FaultSpec, frames: Frames, t: float, step: int) -> Frames:
        message, field = SENSORS[str(spec.sensor)]
        out: Frames = []
        for frame in frames:
            if frame.NAME != message:
                out.append(frame)
                continue
            if spec.mode == "lost":
                self._log.add(spec, step, t, None, gap=message)
                continue
            reading = getattr(frame, field)
            if spec.mode == "offset":
                value = reading + float(spec.value)
            else:
                value = self._stuck_at.setdefault(
                    spec.text, reading if spec.value is None else spec.value
                )
            self._log.add(spec, step, t, None, reading=round(reading, 6), value=round(value, 6))
            out.append(dataclasses.replace(frame, **{field: value}))
        return out
