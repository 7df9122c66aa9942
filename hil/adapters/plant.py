"""Plant node adapter around `hil.plant` (the driver model lives inside the plant).

Each step: advance the physics 10 ms with the latest ECU torque and TCU command (held when they
time out: the last command, within the actuator's limits), then sample the sensors and send
them with the driver inputs and the truth frame.
"""

from __future__ import annotations

from hil.node import STEP_S, Adapter, Frames, Inbox
from hil.plant.params import PlantParams
from hil.plant.plant import Plant, PlantInputs


class PlantAdapter(Adapter):
    role = "PLANT"
    replies = ("ECU_EngineStatus", "TCU_ClutchCmd")
    saturate = ("PLANT_Driveline", "PLANT_Vehicle", "PLANT_Crank", "DRIVER_Input", "HIL_Truth")

    def __init__(self, params: PlantParams, seed: int, duration_s: float) -> None:
        self.plant = Plant(params, seed)
        self.n_steps = int(round(duration_s / STEP_S))
        self._torque_nm = 0.0
        self._cmd_mm = params.actuator.initial_position_mm
        self._speed_m_s: float | None = None  # true vehicle speed of the previous step

    def finished(self, step_index: int) -> bool:
        return step_index >= self.n_steps

    def step(self, inbox: Inbox, step_index: int) -> Frames:
        if step_index > 0:
            ecu = inbox.latest("ECU_EngineStatus")
            if ecu is not None and inbox.valid("ECU_EngineStatus"):
                self._torque_nm = ecu["EngineTorqueActual"]
            cmd = inbox.latest("TCU_ClutchCmd")
            if cmd is not None and inbox.valid("TCU_ClutchCmd"):
                self._cmd_mm = cmd["ThrowoutPosCmd"]
            self.plant.advance(PlantInputs(self._torque_nm, self._cmd_mm))
        out = self.plant.sample()
        t = out.truth
        prev, self._speed_m_s = self._speed_m_s, t.vehicle_speed_m_s
        accel = 0.0 if prev is None else (t.vehicle_speed_m_s - prev) / STEP_S  # mean over the step
        return [
            (
                "PLANT_Driveline",
                {
                    "ClutchSpeed": out.clutch_speed_rad_s,
                    "WheelSpeed": out.wheel_speed_rad_s,
                    "ThrowoutPosMeas": out.throwout_pos_meas_mm,
                },
            ),
            (
                "PLANT_Vehicle",
                {
                    "VehicleSpeed": out.vehicle_speed_m_s,
                    "LoadTorque": out.load_torque_nm,
                    "RoadSlope": out.road_slope_rad,
                },
            ),
            ("PLANT_Crank", {"CrankSpeed": out.crank_speed_rad_s}),
            (
                "DRIVER_Input",
                {
                    "LaunchRequest": int(out.launch_request),
                    "AccelPedal": out.accel_pedal_pct,
                    "BrakePedal": out.brake_pedal_pct,
                },
            ),
            (
                "HIL_Truth",
                {
                    "TrueClutchTorque": t.clutch_torque_mean_nm,
                    "TrueKissPoint": t.kiss_point_mm,
                    "SlipSpeed": t.slip_speed_rad_s,
                    "VehicleAccel": accel,
                    "ClutchState": int(t.clutch_state),
                    "Stalled": int(t.stalled),
                    "EngagementIndex": t.engagement_index % 8,
                },
            ),
        ]
