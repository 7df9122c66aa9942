"""The wiring of the loop, defined once: typed messages (with their validity) -> the inputs of
the ECU, the TCU and the plant, and their outputs -> typed messages.

Pure functions, no CAN and no state: what must be held across steps (the ECU's last valid
engine speed, the plant's last command) is passed in and comes back in the
returned inputs. The CAN node adapters (`hil.node.adapters`) and the CAN-free closed loop
(`hil.run.closedloop`) both call these, so the two cannot map a frame differently.

Safe reactions to a timed-out (invalid) input:

- ECU: a timed-out TCU request is ignored (driver demand and idle control); a lost driver input
  means pedal 0; a lost crank sensor puts the ECU in limp home with its last valid speed
  (``SpeedValid`` = 0 on the bus, which the TCU treats as an ECU fault);
- TCU: every input is passed on with its validity (the firmware takes its safe reaction:
  FAULT, torque request released, clutch opened); before the first frame the values are zero;
- plant: a lost engine status is a fuel cut (0 Nm, the engine runs down); a lost clutch
  command is the actuator's limp home (the clutch opens at its limp-home rate, or the command
  is held: `hil.plant.params.ActuatorParams.limp_home`).
"""

from __future__ import annotations

from typing import NamedTuple

from firmware_sim.ecu.firmware import EcuInputs, EcuOutputs
from firmware_sim.tcu.io import TcuInputs, TcuOutputs
from firmware_sim.values import TorqueRequestMode
from hil.node.inbox import Inbox, Rx
from hil.plant.params import ActuatorParams
from hil.plant.plant import PlantInputs, PlantOutputs, PlantTruth
from hil.protocol.messages import (
    CanMessage,
    DriverInput,
    EcuEngineStatus,
    HilTruth,
    HilTruthEngine,
    HilTruthVehicle,
    PlantCrank,
    PlantDriveline,
    PlantVehicle,
    TcuClutchCmd,
    TcuControlStatus,
    TcuDiag,
    TcuEngineTorqueReq,
    TcuIdentStatus,
    TcuLearnStatus,
    TcuVehicleStatus,
)

#: Outputs limited to their DBC ranges when sent, as a sensor or a logger saturates;
#: commands (TCU_ClutchCmd, TCU_EngineTorqueReq, ECU_EngineStatus) never are.
SATURATED = frozenset(
    {
        "PLANT_Driveline",
        "PLANT_Vehicle",
        "PLANT_Crank",
        "DRIVER_Input",
        "HIL_Truth",
        "HIL_TruthEngine",
        "HIL_TruthVehicle",
        "TCU_ControlStatus",
        "TCU_IdentStatus",
        "TCU_LearnStatus",
        "TCU_VehicleStatus",
        "TCU_Diag",
    }
)

#: TCU_IdentStatus, TCU_LearnStatus and TCU_VehicleStatus go out every this many steps (their DBC cycle time,
#: 100 ms), at the steps whose index is a multiple of it.
IDENT_EVERY_STEPS = 10

# What the TCU reads of an input never received: zeros, passed on as invalid.
_NO_ECU = EcuEngineStatus(False, False, False, 0.0, 0.0, 0.0, False)
_NO_DRIVELINE = PlantDriveline(0.0, 0.0, 0.0)
_NO_VEHICLE = PlantVehicle(0.0, 0.0, 0.0)
_NO_DRIVER = DriverInput(False, 0.0, 0.0)


# -- ECU ------------------------------------------------------------------------------------------
def ecu_inputs(
    crank: Rx[PlantCrank],
    driver: Rx[DriverInput],
    request: Rx[TcuEngineTorqueReq],
    held_speed_rad_s: float,
) -> EcuInputs:
    """The ECU's inputs; `held_speed_rad_s` is the last valid crank speed (the previous step's
    ``engine_speed_rad_s``; the idle speed at start)."""
    speed = crank.message if crank.valid else None
    speed_valid = speed is not None
    req = request.message if request.valid else None
    return EcuInputs(
        engine_speed_rad_s=speed.crank_speed_rad_s if speed is not None else held_speed_rad_s,
        accel_pedal_pct=driver.message.accel_pedal_pct
        if driver.valid and driver.message is not None
        else 0.0,
        torque_request_nm=req.torque_request_nm if req is not None else 0.0,
        request_mode=TorqueRequestMode(int(req.request_mode))
        if req is not None
        else TorqueRequestMode.NONE,
        request_valid=req is not None,
        speed_valid=speed_valid,
    )


def ecu_inputs_of(inbox: Inbox, held_speed_rad_s: float) -> EcuInputs:
    """`ecu_inputs` of the ECU's inbox at its step."""
    return ecu_inputs(
        inbox.rx(PlantCrank), inbox.rx(DriverInput), inbox.rx(TcuEngineTorqueReq), held_speed_rad_s
    )


def ecu_status(out: EcuOutputs) -> EcuEngineStatus:
    return EcuEngineStatus(
        idle_active=out.idle_active,
        request_honoured=out.request_honoured,
        speed_valid=out.speed_valid,
        engine_torque_actual_nm=out.engine_torque_actual_nm,
        engine_speed_rad_s=out.engine_speed_rad_s,
        driver_torque_demand_nm=out.driver_torque_demand_nm,
        rev_limit_active=out.rev_limit_active,
    )


# -- TCU ------------------------------------------------------------------------------------------
def tcu_inputs(
    ecu: Rx[EcuEngineStatus],
    driveline: Rx[PlantDriveline],
    vehicle: Rx[PlantVehicle],
    driver: Rx[DriverInput],
) -> TcuInputs:
    """The TCU's inputs (never the plant's truth: HIL_Truth has no receiver). An ECU without a
    valid engine speed (``SpeedValid`` = 0) counts as an invalid ECU input."""
    e = ecu.message or _NO_ECU
    d = driveline.message or _NO_DRIVELINE
    v = vehicle.message or _NO_VEHICLE
    p = driver.message or _NO_DRIVER
    return TcuInputs(
        engine_torque_nm=e.engine_torque_actual_nm,
        engine_speed_rad_s=e.engine_speed_rad_s,
        driver_torque_demand_nm=e.driver_torque_demand_nm,
        clutch_speed_rad_s=d.clutch_speed_rad_s,
        wheel_speed_rad_s=d.wheel_speed_rad_s,
        throwout_pos_mm=d.throwout_pos_meas_mm,
        vehicle_speed_m_s=v.vehicle_speed_m_s,
        load_torque_nm=v.load_torque_nm,
        road_slope_rad=v.road_slope_rad,
        accel_pedal_pct=p.accel_pedal_pct,
        brake_pedal_pct=p.brake_pedal_pct,
        launch_request=p.launch_request,
        ecu_valid=ecu.valid and e.speed_valid,
        driveline_valid=driveline.valid,
        vehicle_valid=vehicle.valid,
        driver_valid=driver.valid,
        ecu_fresh=ecu.fresh,
        driveline_fresh=driveline.fresh,
    )


def tcu_inputs_of(inbox: Inbox) -> TcuInputs:
    """`tcu_inputs` of the TCU's inbox at its step."""
    return tcu_inputs(
        inbox.rx(EcuEngineStatus),
        inbox.rx(PlantDriveline),
        inbox.rx(PlantVehicle),
        inbox.rx(DriverInput),
    )


def tcu_messages(
    out: TcuOutputs, step_index: int, step_time_us: float, deadline_misses: int
) -> list[CanMessage]:
    """What the TCU sends at step `step_index`: `TcuFrames`, then TCU_IdentStatus,
    TCU_LearnStatus and TCU_VehicleStatus every `IDENT_EVERY_STEPS` steps."""
    messages: list[CanMessage] = list(tcu_frames(out, step_time_us, deadline_misses))
    if step_index % IDENT_EVERY_STEPS == 0:
        messages.append(tcu_ident(out))
        messages.append(tcu_learn(out))
        messages.append(tcu_vehicle(out))
    return messages


class TcuFrames(NamedTuple):
    """The TCU's messages of one step, in sending order: the torque request first, then the
    clutch command (the plant waits for it in lockstep, so the ECU always has the request before
    the next tick), then the status frames."""

    torque_request: TcuEngineTorqueReq
    clutch_cmd: TcuClutchCmd
    control_status: TcuControlStatus
    diag: TcuDiag


def tcu_frames(out: TcuOutputs, step_time_us: float, deadline_misses: int) -> TcuFrames:
    """The TCU's 10 ms messages; `step_time_us` and `deadline_misses` are the node's facts."""
    return TcuFrames(
        TcuEngineTorqueReq(
            request_mode=out.torque_request_mode, torque_request_nm=out.torque_request_nm
        ),
        TcuClutchCmd(state=out.state, throwout_pos_cmd_mm=out.throwout_cmd_mm),
        TcuControlStatus(  # the firmware's numpy scalars as floats (the codec's fast path)
            clutch_torque_setpoint_nm=out.clutch_torque_setpoint_nm,
            clutch_torque_estimate_nm=float(out.clutch_torque_estimate_nm),
            clutch_speed_ref_rad_s=out.clutch_speed_ref_rad_s,
            engine_speed_ref_rad_s=float(out.engine_speed_ref_rad_s),
        ),
        TcuDiag(
            step_time_us=round(step_time_us),
            deadline_misses=deadline_misses % 65536,
            slack=out.slack,
            qp_status=out.qp_status,
            fault_code=out.fault,
            fault_ecu_timeout=out.fault_ecu_timeout,
            fault_plant_timeout=out.fault_plant_timeout,
            fault_driver_timeout=out.fault_driver_timeout,
            fault_qp_fallback=out.fault_qp_fallback,
            fault_stall_risk=out.fault_stall_risk,
            qp_iterations=min(out.qp_iterations, 255),
        ),
    )


def tcu_ident(out: TcuOutputs) -> TcuIdentStatus:
    """Kiss-point identification status (every `IDENT_EVERY_STEPS` steps)."""
    return TcuIdentStatus(
        kisspoint_estimate_mm=out.kisspoint_estimate_mm,
        iterations=min(out.ident_iterations, 255),
        residual_rms_nm=out.ident_residual_rms_nm,
        status=out.ident_status,
        window_samples=min(out.ident_window_samples, 4095),
        slot_counter=out.ident_slots % 256,
    )


def tcu_learn(out: TcuOutputs) -> TcuLearnStatus:
    """The standstill learning's status (every `IDENT_EVERY_STEPS` steps, after IdentStatus)."""
    return TcuLearnStatus(
        learn_state=out.learn_state,
        kisspoint_used_mm=float(out.kisspoint_used_mm),
        friction_scale=float(out.friction_scale),
        kisspoint_std_mm=float(out.kisspoint_std_mm),
        learn_count=out.learn_count % 256,
    )


def tcu_vehicle(out: TcuOutputs) -> TcuVehicleStatus:
    """The vehicle-mass estimate (every `IDENT_EVERY_STEPS` steps, after LearnStatus)."""
    return TcuVehicleStatus(
        mass_estimate_kg=float(out.vehicle_mass_kg),
        mass_std_kg=float(out.vehicle_mass_std_kg),
        model_mass_kg=float(out.model_mass_kg),
        mass_windows=out.mass_windows % 256,
    )


# -- plant ----------------------------------------------------------------------------------------
def plant_inputs(
    engine: Rx[EcuEngineStatus],
    clutch_cmd: Rx[TcuClutchCmd],
    held: PlantInputs,
    limp_home: LimpHomeRamp | None = None,
) -> PlantInputs:
    """The plant's inputs over the next frame; `held` is the previous frame's inputs.

    A timed-out engine status is a fuel cut: 0 Nm combustion torque (the engine runs down on
    its friction and drag, as a real engine without its ECU). A timed-out clutch command is the
    actuator's limp home: with a `limp_home` ramp its set-point falls from the held command by
    `limp_home.step_mm` per frame to `limp_home.open_mm` (the clutch opens); without one the
    held command stays.
    """
    if clutch_cmd.valid and clutch_cmd.message is not None:
        cmd = clutch_cmd.message.throwout_pos_cmd_mm
    elif limp_home is not None:
        cmd = max(held.throwout_cmd_mm - limp_home.step_mm, limp_home.open_mm)
        cmd = min(cmd, held.throwout_cmd_mm)  # never closes: a command below open stays
    else:
        cmd = held.throwout_cmd_mm
    return PlantInputs(
        engine_torque_nm=engine.message.engine_torque_actual_nm
        if engine.valid and engine.message is not None
        else 0.0,
        throwout_cmd_mm=cmd,
    )


class LimpHomeRamp(NamedTuple):
    """The actuator's limp-home opening: the set-point falls `step_mm` per frame to `open_mm`."""

    step_mm: float
    open_mm: float


def limp_home_ramp(actuator: ActuatorParams, frame_s: float) -> LimpHomeRamp | None:
    """The limp-home ramp of `actuator` at frames of `frame_s` (None: it holds the command)."""
    step = actuator.limp_home_step_mm(frame_s)
    return None if step is None else LimpHomeRamp(step, actuator.position_min_mm)


def plant_inputs_of(
    inbox: Inbox, held: PlantInputs, limp_home: LimpHomeRamp | None = None
) -> PlantInputs:
    """`plant_inputs` of the plant's inbox at its step."""
    return plant_inputs(inbox.rx(EcuEngineStatus), inbox.rx(TcuClutchCmd), held, limp_home)


class PlantFrames(NamedTuple):
    """The plant's messages of one step, in sending order (the tick follows them)."""

    driveline: PlantDriveline
    vehicle: PlantVehicle
    crank: PlantCrank
    driver: DriverInput
    truth: HilTruth
    truth_engine: HilTruthEngine
    truth_vehicle: HilTruthVehicle


def plant_frames(out: PlantOutputs) -> PlantFrames:
    """Sensor readings, driver inputs and the truth (for evaluation only) of one sample."""
    t = out.truth
    return PlantFrames(
        *sensor_frames(out), truth_frame(t), truth_engine_frame(t), truth_vehicle_frame(t)
    )


def sensor_frames(
    out: PlantOutputs,
) -> tuple[PlantDriveline, PlantVehicle, PlantCrank, DriverInput]:
    """What the firmware may read of the plant: sensors and driver inputs, never the truth."""
    return (
        PlantDriveline(
            clutch_speed_rad_s=out.clutch_speed_rad_s,
            wheel_speed_rad_s=out.wheel_speed_rad_s,
            throwout_pos_meas_mm=out.throwout_pos_meas_mm,
        ),
        PlantVehicle(
            vehicle_speed_m_s=out.vehicle_speed_m_s,
            load_torque_nm=out.load_torque_nm,
            road_slope_rad=out.road_slope_rad,
        ),
        PlantCrank(crank_speed_rad_s=out.crank_speed_rad_s),
        DriverInput(
            launch_request=out.launch_request,
            accel_pedal_pct=out.accel_pedal_pct,
            brake_pedal_pct=out.brake_pedal_pct,
        ),
    )


def truth_frame(t: PlantTruth) -> HilTruth:
    """HIL_Truth (no receiver: for the log and the report only)."""
    return HilTruth(
        true_clutch_torque_nm=t.clutch_torque_mean_nm,
        true_kiss_point_mm=t.kiss_point_mm,
        slip_speed_rad_s=t.slip_speed_rad_s,
        vehicle_accel_m_s2=t.vehicle_accel_m_s2,
        clutch_state=t.clutch_state,
        engagement_index=t.engagement_index % 8,
    )


def truth_engine_frame(t: PlantTruth) -> HilTruthEngine:
    """HIL_TruthEngine (no receiver): the true engine and clutch speeds, the run's minimum
    engine speed and the stall flag, one source (the plant's integration steps) for both."""
    return HilTruthEngine(
        true_engine_speed_rad_s=t.engine_speed_rad_s,
        true_clutch_speed_rad_s=t.clutch_speed_rad_s,
        min_engine_speed_rad_s=t.min_engine_speed_rad_s,
        stalled=t.stalled,
    )


def truth_vehicle_frame(t: PlantTruth) -> HilTruthVehicle:
    """HIL_TruthVehicle (no receiver): the true travelled position, whether the brake holds the
    standing wheel, the driver's phase, the true friction scale and mass (`PlantTruth`)."""
    return HilTruthVehicle(
        true_position_m=t.position_m,
        wheel_held=t.wheel_held,
        driver_phase=t.driver_phase,
        true_friction_scale=t.friction_scale,
        true_mass_kg=min(round(t.vehicle_mass_kg), 4095),
    )
