"""TCU node adapter around `firmware_sim.tcu.app.TcuApp`.

Inputs are the DBC messages the TCU receives (never HIL_Truth, which has no receiver); a timed-out
input is passed on as invalid and the firmware takes its safe reaction (FAULT: torque request
released, clutch opened). Outputs per step: the torque request first, then the clutch command
(the plant waits for the latter in lockstep, so the ECU always has the request before the next
tick), then the status frames; TCU_IdentStatus every 100 ms.
"""

from __future__ import annotations

from firmware_sim.tcu.app import TcuApp
from firmware_sim.tcu.io import TcuInputs, TcuOutputs
from firmware_sim.tcu.params import TcuParams
from hil.node import Adapter, Frames, Inbox

IDENT_EVERY_STEPS = 10


class TcuAdapter(Adapter):
    role = "TCU"
    wait_after_tick = ("ECU_EngineStatus",)
    saturate = ("TCU_ControlStatus", "TCU_IdentStatus", "TCU_Diag")

    def __init__(self, params: TcuParams) -> None:
        self.app = TcuApp(params)

    def inputs(self, inbox: Inbox) -> TcuInputs:
        ecu = inbox.latest("ECU_EngineStatus") or {}
        drv = inbox.latest("PLANT_Driveline") or {}
        veh = inbox.latest("PLANT_Vehicle") or {}
        pedals = inbox.latest("DRIVER_Input") or {}
        return TcuInputs(
            engine_torque_nm=ecu.get("EngineTorqueActual", 0.0),
            engine_speed_rad_s=ecu.get("EngineSpeed", 0.0),
            driver_torque_demand_nm=ecu.get("DriverTorqueDemand", 0.0),
            clutch_speed_rad_s=drv.get("ClutchSpeed", 0.0),
            wheel_speed_rad_s=drv.get("WheelSpeed", 0.0),
            throwout_pos_mm=drv.get("ThrowoutPosMeas", 0.0),
            vehicle_speed_m_s=veh.get("VehicleSpeed", 0.0),
            load_torque_nm=veh.get("LoadTorque", 0.0),
            road_slope_rad=veh.get("RoadSlope", 0.0),
            accel_pedal_pct=pedals.get("AccelPedal", 0.0),
            brake_pedal_pct=pedals.get("BrakePedal", 0.0),
            launch_request=bool(pedals.get("LaunchRequest", 0)),
            ecu_valid=inbox.valid("ECU_EngineStatus") and ecu.get("SpeedValid", 0) == 1,
            driveline_valid=inbox.valid("PLANT_Driveline"),
            vehicle_valid=inbox.valid("PLANT_Vehicle"),
            driver_valid=inbox.valid("DRIVER_Input"),
        )

    def step(self, inbox: Inbox, step_index: int) -> Frames:
        out = self.app.step(self.inputs(inbox))
        frames = self.frames(out)
        if step_index % IDENT_EVERY_STEPS == 0:
            frames.append(self.ident_frame(out))
        return frames

    def frames(self, out: TcuOutputs) -> Frames:
        return [
            (
                "TCU_EngineTorqueReq",
                {
                    "RequestMode": int(out.torque_request_mode),
                    "TorqueRequest": out.torque_request_nm,
                },
            ),
            ("TCU_ClutchCmd", {"TcuState": int(out.state), "ThrowoutPosCmd": out.throwout_cmd_mm}),
            (
                "TCU_ControlStatus",
                {
                    "ClutchTorqueSetpoint": out.clutch_torque_setpoint_nm,
                    "ClutchTorqueEstimate": out.clutch_torque_estimate_nm,
                    "ClutchSpeedRef": out.clutch_speed_ref_rad_s,
                    "EngineSpeedRef": out.engine_speed_ref_rad_s,
                },
            ),
            (
                "TCU_Diag",
                {
                    "StepTime": round(self.last_step_us),
                    "DeadlineMisses": self.deadline_misses % 65536,
                    "Slack": out.slack,
                    "QpStatus": int(out.qp_status),
                    "FaultCode": int(out.fault),
                    "FaultEcuTimeout": int(out.fault_ecu_timeout),
                    "FaultPlantTimeout": int(out.fault_plant_timeout),
                    "FaultDriverTimeout": int(out.fault_driver_timeout),
                    "FaultQpFallback": int(out.fault_qp_fallback),
                    "FaultStallRisk": int(out.fault_stall_risk),
                    "QpIterations": min(out.qp_iterations, 255),
                },
            ),
        ]

    @staticmethod
    def ident_frame(out: TcuOutputs) -> tuple[str, dict[str, float]]:
        return (
            "TCU_IdentStatus",
            {
                "KissPointEstimate": out.kisspoint_estimate_mm,
                "Iterations": min(out.ident_iterations, 255),
                "ResidualRms": out.ident_residual_rms_nm,
                "IdentStatus": int(out.ident_status),
                "WindowSamples": min(out.ident_window_samples, 4095),
                "SlotCounter": out.ident_slots % 256,
            },
        )
