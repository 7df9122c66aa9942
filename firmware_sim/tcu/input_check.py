"""Input checks of the TCU: which needed inputs are missing or rejected (the FAULT codes).

Status codes, not exceptions: a timed-out or non-finite input is reported, never raised, so
the step that follows can take its safe reaction.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_sim._checks import is_finite_number
from firmware_sim.tcu.io import TcuInputs
from firmware_sim.values import FaultCode

__all__ = ["InputCheck", "check_inputs"]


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


def _finite(inputs: TcuInputs, names: tuple[str, ...]) -> bool:
    for name in names:
        if not is_finite_number(getattr(inputs, name)):
            return False
    return True


def check_inputs(inputs: TcuInputs) -> InputCheck:
    """Classify the inputs: all four frames (ECU, driveline, vehicle, driver) are needed.

    A timed-out frame (`*_valid` False) sets its timeout flag; a valid frame with a non-finite
    value is INPUT_REJECTED. The fault code is the most severe one (lowest non-zero value).
    """
    ecu_to = not inputs.ecu_valid
    plant_to = not (inputs.driveline_valid and inputs.vehicle_valid)
    driver_to = not inputs.driver_valid
    ecu_bad = inputs.ecu_valid and not _finite(inputs, _ECU_FIELDS)
    rejected = (
        ecu_bad
        or (inputs.driveline_valid and not _finite(inputs, _DRIVELINE_FIELDS))
        or (inputs.vehicle_valid and not _finite(inputs, _VEHICLE_FIELDS))
        or (inputs.driver_valid and not _finite(inputs, _DRIVER_FIELDS))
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
