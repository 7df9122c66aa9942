"""Engine ECU firmware: torque map, TCU request arbitration, idle/anti-stall floor, limits and
torque build-up, as a pure 10 ms step. No CAN code here (never imports python-can/cantools)."""

from firmware_sim.ecu.firmware import (
    EcuFirmware,
    EcuInputs,
    EcuOutputs,
    EcuState,
    driver_demand_nm,
    ecu_step,
)
from firmware_sim.ecu.params import EcuParams
from firmware_sim.ecu.torque_map import interpolate_map
from firmware_sim.values import TorqueRequestMode

__all__ = [
    "EcuFirmware",
    "EcuInputs",
    "EcuOutputs",
    "EcuParams",
    "EcuState",
    "TorqueRequestMode",
    "driver_demand_nm",
    "ecu_step",
    "interpolate_map",
]
