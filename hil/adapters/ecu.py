"""ECU node adapter around `firmware_sim.ecu`.

Safe reactions: a timed-out TCU request is ignored (driver demand and idle control); a lost
driver input means pedal 0; a lost crank sensor puts the ECU in limp home (idle feed-forward
torque, no idle control, no TCU request) with ``SpeedValid`` = 0 on the bus, which the TCU
treats as an ECU fault.
"""

from __future__ import annotations

from firmware_sim.ecu.firmware import EcuFirmware, EcuInputs
from firmware_sim.ecu.params import EcuParams, TorqueRequestMode
from hil.node import Adapter, Frames, Inbox


class EcuAdapter(Adapter):
    role = "ECU"

    def __init__(self, params: EcuParams) -> None:
        self.firmware = EcuFirmware(params)
        self._speed = params.idle_speed_rad_s

    def step(self, inbox: Inbox, step_index: int) -> Frames:
        crank = inbox.latest("PLANT_Crank")
        speed_valid = crank is not None and inbox.valid("PLANT_Crank")
        if speed_valid:
            self._speed = crank["CrankSpeed"]
        driver = inbox.latest("DRIVER_Input") if inbox.valid("DRIVER_Input") else None
        request = inbox.latest("TCU_EngineTorqueReq")
        request_valid = request is not None and inbox.valid("TCU_EngineTorqueReq")
        out = self.firmware.step(
            EcuInputs(
                engine_speed_rad_s=self._speed,
                accel_pedal_pct=driver["AccelPedal"] if driver else 0.0,
                torque_request_nm=request["TorqueRequest"] if request_valid else 0.0,
                request_mode=TorqueRequestMode(int(request["RequestMode"])) if request_valid else 0,
                request_valid=request_valid,
                speed_valid=speed_valid,
            )
        )
        return [
            (
                "ECU_EngineStatus",
                {
                    "IdleActive": int(out.idle_active),
                    "RequestHonoured": int(out.request_honoured),
                    "SpeedValid": int(out.speed_valid),
                    "EngineTorqueActual": out.engine_torque_actual_nm,
                    "EngineSpeed": out.engine_speed_rad_s,
                    "DriverTorqueDemand": out.driver_torque_demand_nm,
                },
            )
        ]
