"""Faults in the plant: its sensors, the throwout actuator and the clutch's kiss point
(`FaultyPlant`, wrapping the plant node's adapter).

``sensor``: ``lost`` (the sensor gives no reading: the frame that carries only it,
PLANT_Crank, is not sent), ``offset`` (the reading plus `value`, in the sensor's unit) or
``stuck`` (the reading at the fault's start, or `value`). ``actuator``: ``stuck`` (the bearing
stops where it is, or moves to `value` mm and stays: it no longer follows the TCU) or ``slow``
(its time constant times `value`, its rate limit divided by it). ``kiss_shift``: the true kiss
point of the current and every later engagement moved by `delta_mm` (a clutch's wear or a
thermal shift; `hil.plant.actuator.KissPointTracker.shift`), for the fault's window (default:
to the end); several at once add up. Faults act in the plant's step at the time of that step
(the frame that ends at it); sensor faults on the readings after the noise. A ``kiss_shift``
records an event when the shift it applies changes (its start, and its end if it has one).
`check_plant_faults` checks the plant faults against the scenario's plant before a run.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from hil.faults.record import FaultLog
from hil.faults.spec import SENSORS, FaultError, FaultSpec
from hil.node.adapters.base import Frames, Inbox, StepContext
from hil.plant.actuator import ActuatorLag, ActuatorModel
from hil.plant.params import PlantParams

if TYPE_CHECKING:
    from hil.node.adapters.plant import PlantAdapter


def check_plant_faults(specs: Sequence[FaultSpec], params: PlantParams) -> None:
    """`FaultError` naming the fault and its key when a plant fault does not fit the plant: the
    ``kiss_shift`` faults active at once must keep every kiss point the scenario's clutch lists
    inside (open_threshold_mm, close_point_mm) (with a drift per engagement, the plant checks
    each later engagement's kiss point when it begins, as it does the drift's)."""
    clutch = params.clutch
    shifts = [s for s in specs if s.kind == "kiss_shift"]
    lo, hi = clutch.open_threshold_mm, clutch.close_point_mm
    for spec in shifts:  # the sum of the shifts is largest at some fault's start
        delta = sum(_shift_mm(s) for s in shifts if s.active(spec.start_s))
        what = f"delta_mm={spec.delta_mm:g}" + (
            f" (with the other shifts active then: {delta:g})" if delta != spec.delta_mm else ""
        )
        for x in clutch.kiss_points_mm or (clutch.kiss_point_mm,):
            if not lo < x + delta < hi:
                raise FaultError(
                    f"--fault {spec.text!r}: kiss_shift: {what} moves the true kiss point "
                    f"{x:g} mm to {x + delta:g} mm, outside (clutch.open_threshold_mm={lo:g}, "
                    f"clutch.close_point_mm={hi:g})"
                )


def _shift_mm(spec: FaultSpec) -> float:
    """A kiss_shift's `delta_mm` (a key it requires)."""
    assert spec.delta_mm is not None
    return float(spec.delta_mm)


def _value(spec: FaultSpec) -> float:
    """The `value` of a fault whose mode requires one (`hil.faults.checks`)."""
    assert spec.value is not None
    return float(spec.value)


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

    def __init__(self, adapter: PlantAdapter, specs: list[FaultSpec], log: FaultLog) -> None:
        self._adapter = adapter
        self._specs = specs
        self._log = log
        plant = adapter.plant
        self._plant = plant
        normal = plant.actuator
        assert isinstance(normal, ActuatorLag)  # the plant's own (faults wrap it once)
        self._normal = normal
        self._step_s = plant.params.step_s
        self._stuck_at: dict[str, float] = {}
        self._shifts = [s for s in specs if s.kind == "kiss_shift"]
        self._shift_mm: dict[str, float] = {}  # the shift each kiss_shift applies now

    def __getattr__(self, name: str) -> Any:
        return getattr(self._adapter, name)

    def step(self, inbox: Inbox, ctx: StepContext) -> Frames:
        t = ctx.time_s
        self._plant.actuator = self._actuator_at(t, ctx.step_index)
        if self._shifts:
            self._kiss_shift_at(t, ctx.step_index)
        frames = self._adapter.step(inbox, ctx)
        for spec in self._specs:
            if spec.kind == "sensor" and spec.active(t):
                frames = self._sensor(spec, frames, t, ctx.step_index)
        return frames

    def _actuator_at(self, t: float, step: int) -> ActuatorModel:
        for spec in self._specs:
            if spec.kind == "actuator" and spec.active(t):
                self._log.add(spec, step, t, None, mode=spec.mode)
                if spec.mode == "slow":
                    return _slow(self._normal, _value(spec), self._step_s)
                return _StuckActuator(self._normal, spec.value)
        return self._normal

    def _kiss_shift_at(self, t: float, step: int) -> None:
        """The kiss shifts active at `t` applied to the plant's kiss point; an event for each
        whose shift changed."""
        changed = []
        for spec in self._shifts:
            delta = _shift_mm(spec) if spec.active(t) else 0.0
            if self._shift_mm.get(spec.text, 0.0) != delta:
                self._shift_mm[spec.text] = delta
                changed.append((spec, delta))
        if not changed:
            return
        self._plant.kiss_shift_mm = sum(self._shift_mm.values())
        kiss = self._plant.kiss_point_mm
        for spec, delta in changed:
            self._log.add(spec, step, t, None, delta_mm=delta, kiss_point_mm=round(kiss, 6))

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
                value = reading + _value(spec)
            else:
                value = self._stuck_at.setdefault(
                    spec.text, reading if spec.value is None else spec.value
                )
            self._log.add(spec, step, t, None, reading=round(reading, 6), value=round(value, 6))
            out.append(dataclasses.replace(frame, **{field: value}))
        return out
