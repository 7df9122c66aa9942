"""What one TCU step hands from stage to stage (`firmware_sim.tcu.app`): the sensed values of
stage 1 and the commands of stage 4, plain records."""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_sim._checks import is_finite_number
from firmware_sim._frozen import quick_init
from firmware_sim.tcu.input_check import InputCheck
from firmware_sim.tcu.io import TcuInputs
from firmware_sim.values import QpStatus, TorqueRequestMode

__all__ = ["SPEED_REF_MAX_RAD_S", "Commands", "Sensed", "measured_refs", "number"]

SPEED_REF_MAX_RAD_S = 650.0  # range of the DBC's speed-reference signals


def number(value: object) -> float:
    """value if it is a finite number, else NaN (a rejected input: the step goes on)."""
    return value if is_finite_number(value) else math.nan


@quick_init
@dataclass(frozen=True)
class Sensed:
    """What estimation makes of this step's inputs (stage 1)."""

    check: InputCheck
    time_s: float
    engine_speed_rad_s: float
    """The Kalman-filtered engine speed (the measured one while the ECU's frame is not usable)."""
    torque_estimate_nm: float
    """T_fc of (16b), NaN while the ECU's frame is not usable."""
    slip_rad_s: float
    """w_e - w_c as measured."""
    frame_slip_rad_s: float
    """The slip over the last frame (the mean of this sample's and the last)."""
    frame_throwout_mm: float
    """The bearing position over the last frame (the mean of this sample's and the last)."""
    wheel_speed_rad_s: float
    """The wheel speed of the observer (`WheelSpeedObserver`; NaN without a measurement)."""


@quick_init
@dataclass(frozen=True)
class Commands:
    """What the state's commands put in the outputs besides the clutch command and set-point."""

    torque_request_mode: TorqueRequestMode = TorqueRequestMode.NONE
    torque_request_nm: float = 0.0
    qp_status: QpStatus = QpStatus.NOT_RUN
    qp_iterations: int = 0
    slack: float = 0.0
    engine_speed_ref_rad_s: float = 0.0
    clutch_speed_ref_rad_s: float = 0.0


def measured_refs(inputs: TcuInputs, sensed: Sensed) -> tuple[float, float]:
    """The speed 'references' reported outside the MPC states: the speeds themselves."""
    we_ref = (
        min(max(sensed.engine_speed_rad_s, 0.0), SPEED_REF_MAX_RAD_S)
        if sensed.check.ecu_ok
        else 0.0
    )
    wc_ok = inputs.driveline_valid and is_finite_number(inputs.clutch_speed_rad_s)
    wc_ref = min(max(inputs.clutch_speed_rad_s, 0.0), SPEED_REF_MAX_RAD_S) if wc_ok else 0.0
    return we_ref, wc_ref
