"""ECU node adapter around `firmware_sim.ecu` (safe reactions: `hil.node.wiring`)."""

from __future__ import annotations

from types import MappingProxyType

from firmware_sim.ecu.firmware import EcuFirmware
from firmware_sim.ecu.params import EcuParams
from hil.node.adapters.base import Adapter, Frames, Inbox, StepContext
from hil.node.wiring import ecu_inputs_of, ecu_status


class EcuAdapter(Adapter):
    role = "ECU"
    phase_offset_s = 0.002  # after the plant's sensor frames and tick
    reactions = MappingProxyType(
        {
            "TCU_EngineTorqueReq": "request ignored: driver demand and idle control",
            "DRIVER_Input": "pedal 0 %",
            "PLANT_Crank": "limp home: idle torque, SpeedValid = 0",
        }
    )

    def __init__(self, params: EcuParams) -> None:
        self.firmware = EcuFirmware(params)
        self._speed_rad_s = params.idle_speed_rad_s  # last valid crank speed

    def step(self, inbox: Inbox, ctx: StepContext) -> Frames:
        inputs = ecu_inputs_of(inbox, self._speed_rad_s)
        self._speed_rad_s = inputs.engine_speed_rad_s
        return [ecu_status(self.firmware.step(inputs))]
