"""Input checks of the TCU: which needed inputs are missing or rejected (the FAULT codes).

Status codes, not exceptions: a timed-out or non-finite input is reported, never raised, so
the step that follows can take its safe reaction. `InputDebounce` comes first: it bridges
isolated losses (an input flagged invalid for a step or two) with the input's last valid
values, so only a loss that lasts is a fault.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

from firmware_sim._checks import is_finite_number, require
from firmware_sim._frozen import quick_init
from firmware_sim.tcu.io import TcuInputs
from firmware_sim.values import FaultCode

__all__ = ["InputCheck", "InputDebounce", "check_inputs"]


@quick_init
@dataclass(frozen=True)
class InputCheck:
    """Which needed inputs are missing: the timeout flags of TCU_Diag and the fault code."""

    fault: FaultCode
    ecu_timeout: bool
    plant_timeout: bool
    driver_timeout: bool
    rejected: bool
    """A valid-flagged input carries a non-finite value."""
    ecu_rejected: bool = False
    """The ECU frame is valid but carries a non-finite value."""

    @property
    def ok(self) -> bool:
        return self.fault is FaultCode.NONE

    @property
    def ecu_ok(self) -> bool:
        """The ECU's torque and speed are usable (the estimator may run)."""
        return not self.ecu_timeout and not self.ecu_rejected


_ECU_FIELDS = ("engine_torque_nm", "engine_speed_rad_s", "driver_torque_demand_nm")
_DRIVELINE_FIELDS = ("clutch_speed_rad_s", "wheel_speed_rad_s", "throwout_pos_mm")
_VEHICLE_FIELDS = ("vehicle_speed_m_s", "load_torque_nm", "road_slope_rad")
_DRIVER_FIELDS = ("accel_pedal_pct", "brake_pedal_pct")

#: Each validity flag of `TcuInputs`: the numeric fields it covers (checked finite) and every
#: field held with them while a loss is bridged.
_GROUPS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "ecu_valid": (_ECU_FIELDS, _ECU_FIELDS),
    "driveline_valid": (_DRIVELINE_FIELDS, _DRIVELINE_FIELDS),
    "vehicle_valid": (_VEHICLE_FIELDS, _VEHICLE_FIELDS),
    "driver_valid": (_DRIVER_FIELDS, (*_DRIVER_FIELDS, "launch_request")),
}


#: Per group: a getter of its numeric fields and one of its held fields (tuples of values).
_GETTERS = {
    flag: (attrgetter(*numeric, "ecu_valid"), attrgetter(*held, "ecu_valid"))
    for flag, (numeric, held) in _GROUPS.items()
}
_FIELDS_GETTER = {names: attrgetter(*names, "ecu_valid") for names, _ in _GROUPS.values()}
#: What `InputDebounce.step` loops over: (flag, held fields, numeric getter, held getter).
_DEBOUNCED = tuple((flag, held, *_GETTERS[flag]) for flag, (_, held) in _GROUPS.items())


def _all_finite(values: tuple[object, ...]) -> bool:
    """All but the last of the values (the padding of the getters) are finite numbers."""
    for value in values[:-1]:
        if type(value) is float:  # the common case, without a call
            if not math.isfinite(value):
                return False
        elif not is_finite_number(value):
            return False
    return True


def _finite(inputs: TcuInputs, names: tuple[str, ...]) -> bool:
    return _all_finite(_FIELDS_GETTER[names](inputs))


def check_inputs(inputs: TcuInputs, finite: tuple[bool, ...] | None = None) -> InputCheck:
    """Classify the inputs: all four frames (ECU, driveline, vehicle, driver) are needed.

    A timed-out frame (`*_valid` False) sets its timeout flag; a valid frame with a non-finite
    value is INPUT_REJECTED. The fault code is the most severe one (lowest non-zero value).
    finite: whether each valid group's values are finite (ECU, driveline, vehicle, driver),
    when the caller already knows it for these very inputs (`InputDebounce.finite_of`).
    """
    ecu_to = not inputs.ecu_valid
    plant_to = not (inputs.driveline_valid and inputs.vehicle_valid)
    driver_to = not inputs.driver_valid
    if finite is None:
        ecu_bad = inputs.ecu_valid and not _finite(inputs, _ECU_FIELDS)
        rejected = (
            ecu_bad
            or (inputs.driveline_valid and not _finite(inputs, _DRIVELINE_FIELDS))
            or (inputs.vehicle_valid and not _finite(inputs, _VEHICLE_FIELDS))
            or (inputs.driver_valid and not _finite(inputs, _DRIVER_FIELDS))
        )
    else:
        ecu_bad = inputs.ecu_valid and not finite[0]
        rejected = (
            ecu_bad
            or (inputs.driveline_valid and not finite[1])
            or (inputs.vehicle_valid and not finite[2])
            or (inputs.driver_valid and not finite[3])
        )
    if ecu_to:
        fault = FaultCode.ECU_TIMEOUT
    elif plant_to:
        fault = FaultCode.PLANT_TIMEOUT
    elif driver_to:
        fault = FaultCode.DRIVER_TIMEOUT
    elif rejected:
        fault = FaultCode.INPUT_REJECTED
    else:
        fault = FaultCode.NONE
    return InputCheck(
        fault=fault,
        ecu_timeout=ecu_to,
        plant_timeout=plant_to,
        driver_timeout=driver_to,
        rejected=rejected,
        ecu_rejected=ecu_bad,
    )


class InputDebounce:
    """Bridges isolated lost input frames; a loss that lasts stays a timeout.

    Per validity flag of `TcuInputs` a debounce count: +1 for a step with the flag False, -1
    (down to 0) for a step with it True, capped at `debounce_steps`. While the flag is False
    and the count is below `debounce_steps`, the flag is set True again and the group's fields
    carry its last valid (and finite) values: an input that is never lost for long does not
    fault the TCU. Once the count reaches `debounce_steps` the timeout passes through (the
    fault); after a long loss a single lost step is then a fault again at once (the count
    decays one step per valid step), so frequent losses cannot hide behind short gaps. An input
    never seen valid is never bridged.
    """

    def __init__(self, debounce_steps: int) -> None:
        require(
            isinstance(debounce_steps, int) and debounce_steps >= 1,
            "InputDebounce.debounce_steps",
            debounce_steps,
            "be an int >= 1",
        )
        self.debounce_steps = debounce_steps
        self._count = dict.fromkeys(_GROUPS, 0)
        # per group: the last inputs in which it was valid and finite (its held values are
        # read from them only when a loss is bridged)
        self._last: dict[str, TcuInputs] = {}
        """Steps in which at least one lost input was bridged (a statistic)."""
        self._checked: TcuInputs | None = None  # the inputs `_finite` is of
        self._finite: tuple[bool, ...] = (True, True, True, True)

    def finite_of(self, inputs: TcuInputs) -> tuple[bool, ...] | None:
        """For the inputs the last `step` returned unchanged: whether each valid group's values
        are finite (ECU, driveline, vehicle, driver; True for an invalid group), as
        `check_inputs` takes it; None for any other inputs."""
        return self._finite if inputs is self._checked else None

    def step(self, inputs: TcuInputs) -> TcuInputs:
        """The inputs the checks and the controller see this step."""
        changes: dict[str, Any] = {}
        count = self._count
        finite = []
        for flag, held, get_numeric, get_held in _DEBOUNCED:
            if getattr(inputs, flag):
                if count[flag]:
                    count[flag] -= 1
                ok = _all_finite(get_numeric(inputs))
                finite.append(ok)
                if ok:
                    self._last[flag] = inputs
                continue
            finite.append(True)
            count[flag] = min(count[flag] + 1, self.debounce_steps)
            last = self._last.get(flag)
            if last is not None and count[flag] < self.debounce_steps:
                changes[flag] = True
                changes.update(zip(held, get_held(last), strict=False))  # without the padding
        if not changes:
            self._checked, self._finite = inputs, tuple(finite)
            return inputs
        self._checked = None
        return dataclasses.replace(inputs, **changes)
