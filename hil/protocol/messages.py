"""Typed messages: one frozen dataclass per DBC message, fields with units in their names.

Each field names its DBC signal (``signal("EngineTorqueActual")``); `hil.protocol` checks every
class against the DBC when it loads (`hil.protocol.binding`): every signal except the E2E ones
(CRC, AliveCounter) has a field and every field a signal, 1-bit signals are ``bool``,
value-table signals their ``IntEnum``, integer counts ``int``, scaled values ``float`` with the
DBC unit as the name's suffix. The E2E protection (CRC, AliveCounter) and the SecOC
authentication (Freshness, Mac, Epoch: `hil.protocol.secoc`) are the protocol's business,
never a field; a cryptographic PDU's typed message holds only its message link.

Pure data (no CAN, no DBC): the wiring (`hil.node.wiring`) and the CAN-free closed loop use these
classes without a bus.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar, cast

from firmware_sim._frozen import quick_init
from firmware_sim.values import (
    FaultCode,
    IdentStatus,
    LearnState,
    QpStatus,
    TcuState,
    TorqueRequestMode,
)
from hil.protocol.timebase import TICK
from hil.protocol.values import ClutchState, DriverPhase, JoinNode, RunState

SIGNAL = "dbc_signal"


def signal(name: str) -> Any:
    """A dataclass field carried by DBC signal `name`."""
    return dataclasses.field(metadata={SIGNAL: name})


class CanMessage:
    """Base of the typed messages; ``NAME`` is the DBC message name."""

    __slots__ = ()
    NAME: ClassVar[str]
    if TYPE_CHECKING:  # every typed message is a dataclass (`dataclasses.fields`, `replace`)
        __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]


_F = TypeVar("_F", bound=Callable[..., Any])


def _cache(fn: _F) -> _F:
    """`functools.cache` that keeps `fn`'s signature for the type checker (mypy does not take
    a ``type[...]`` argument as Hashable, which a class is)."""
    return cast(_F, functools.cache(fn))


@_cache
def signal_fields(cls: type[CanMessage]) -> tuple[tuple[str, str], ...]:
    """``(field name, DBC signal name)`` of each field of `cls`, in field order."""
    out = []
    for f in dataclasses.fields(cls):
        if SIGNAL not in f.metadata:
            raise TypeError(
                f"{cls.__name__}.{f.name}: no DBC signal (use hil.protocol.messages.signal)"
            )
        out.append((f.name, f.metadata[SIGNAL]))
    return tuple(out)


def as_signals(message: CanMessage) -> dict[str, int | float]:
    """The message as DBC signal name -> plain number (bools and enumerations as int)."""
    return {
        sig: (int(v) if isinstance(v, int) else v)
        for name, sig in signal_fields(type(message))
        for v in (getattr(message, name),)
    }


@dataclass(frozen=True, slots=True)
class HilTick(CanMessage):
    NAME: ClassVar[str] = TICK
    step_index: int = signal("StepIndex")
    run_state: RunState = signal("RunState")
    run_id: int = signal("RunId")


@dataclass(frozen=True, slots=True)
class EcuEngineStatus(CanMessage):
    NAME: ClassVar[str] = "ECU_EngineStatus"
    idle_active: bool = signal("IdleActive")
    request_honoured: bool = signal("RequestHonoured")
    speed_valid: bool = signal("SpeedValid")
    engine_torque_actual_nm: float = signal("EngineTorqueActual")
    engine_speed_rad_s: float = signal("EngineSpeed")
    driver_torque_demand_nm: float = signal("DriverTorqueDemand")
    rev_limit_active: bool = signal("RevLimitActive")


@dataclass(frozen=True, slots=True)
class TcuClutchCmd(CanMessage):
    NAME: ClassVar[str] = "TCU_ClutchCmd"
    state: TcuState = signal("TcuState")
    throwout_pos_cmd_mm: float = signal("ThrowoutPosCmd")


@dataclass(frozen=True, slots=True)
class TcuEngineTorqueReq(CanMessage):
    NAME: ClassVar[str] = "TCU_EngineTorqueReq"
    request_mode: TorqueRequestMode = signal("RequestMode")
    torque_request_nm: float = signal("TorqueRequest")


@dataclass(frozen=True, slots=True)
class TcuControlStatus(CanMessage):
    NAME: ClassVar[str] = "TCU_ControlStatus"
    clutch_torque_setpoint_nm: float = signal("ClutchTorqueSetpoint")
    clutch_torque_estimate_nm: float = signal("ClutchTorqueEstimate")
    clutch_speed_ref_rad_s: float = signal("ClutchSpeedRef")
    engine_speed_ref_rad_s: float = signal("EngineSpeedRef")


@dataclass(frozen=True, slots=True)
class PlantDriveline(CanMessage):
    NAME: ClassVar[str] = "PLANT_Driveline"
    clutch_speed_rad_s: float = signal("ClutchSpeed")
    wheel_speed_rad_s: float = signal("WheelSpeed")
    throwout_pos_meas_mm: float = signal("ThrowoutPosMeas")


@dataclass(frozen=True, slots=True)
class PlantVehicle(CanMessage):
    NAME: ClassVar[str] = "PLANT_Vehicle"
    vehicle_speed_m_s: float = signal("VehicleSpeed")
    load_torque_nm: float = signal("LoadTorque")
    road_slope_rad: float = signal("RoadSlope")


@dataclass(frozen=True, slots=True)
class PlantCrank(CanMessage):
    NAME: ClassVar[str] = "PLANT_Crank"
    crank_speed_rad_s: float = signal("CrankSpeed")


@dataclass(frozen=True, slots=True)
class DriverInput(CanMessage):
    NAME: ClassVar[str] = "DRIVER_Input"
    launch_request: bool = signal("LaunchRequest")
    accel_pedal_pct: float = signal("AccelPedal")
    brake_pedal_pct: float = signal("BrakePedal")


@dataclass(frozen=True, slots=True)
class TcuIdentStatus(CanMessage):
    NAME: ClassVar[str] = "TCU_IdentStatus"
    kisspoint_estimate_mm: float = signal("KissPointEstimate")
    iterations: int = signal("Iterations")
    residual_rms_nm: float = signal("ResidualRms")
    status: IdentStatus = signal("IdentStatus")
    window_samples: int = signal("WindowSamples")
    slot_counter: int = signal("SlotCounter")


@dataclass(frozen=True, slots=True)
class TcuDiag(CanMessage):
    NAME: ClassVar[str] = "TCU_Diag"
    step_time_us: int = signal("StepTime")
    deadline_misses: int = signal("DeadlineMisses")
    slack: float = signal("Slack")
    qp_status: QpStatus = signal("QpStatus")
    fault_code: FaultCode = signal("FaultCode")
    fault_ecu_timeout: bool = signal("FaultEcuTimeout")
    fault_plant_timeout: bool = signal("FaultPlantTimeout")
    fault_driver_timeout: bool = signal("FaultDriverTimeout")
    fault_qp_fallback: bool = signal("FaultQpFallback")
    fault_stall_risk: bool = signal("FaultStallRisk")
    qp_iterations: int = signal("QpIterations")


@dataclass(frozen=True, slots=True)
class TcuLearnStatus(CanMessage):
    """The standstill learning (every 10th step, with TCU_IdentStatus)."""

    NAME: ClassVar[str] = "TCU_LearnStatus"
    learn_state: LearnState = signal("LearnState")
    kisspoint_used_mm: float = signal("KissPointUsed")
    friction_scale: float = signal("FrictionScale")
    kisspoint_std_mm: float = signal("KissPointStd")
    learn_count: int = signal("LearnCount")


@dataclass(frozen=True, slots=True)
class TcuVehicleStatus(CanMessage):
    """The vehicle-mass estimate (every 10th step, after TCU_LearnStatus)."""

    NAME: ClassVar[str] = "TCU_VehicleStatus"
    mass_estimate_kg: float = signal("MassEstimate")
    mass_std_kg: float = signal("MassStd")
    model_mass_kg: float = signal("ModelMass")
    mass_windows: int = signal("MassWindows")


@dataclass(frozen=True, slots=True)
class HilTruth(CanMessage):
    NAME: ClassVar[str] = "HIL_Truth"
    true_clutch_torque_nm: float = signal("TrueClutchTorque")
    true_kiss_point_mm: float = signal("TrueKissPoint")
    slip_speed_rad_s: float = signal("SlipSpeed")
    vehicle_accel_m_s2: float = signal("VehicleAccel")
    clutch_state: ClutchState = signal("ClutchState")
    engagement_index: int = signal("EngagementIndex")


@dataclass(frozen=True, slots=True)
class HilLogAck(CanMessage):
    """The recorder of a lockstep run holds every frame of step `step_index` (`hil.run.recorder`)."""

    NAME: ClassVar[str] = "HIL_LogAck"
    step_index: int = signal("StepIndex")


@dataclass(frozen=True, slots=True)
class HilTruthEngine(CanMessage):
    NAME: ClassVar[str] = "HIL_TruthEngine"
    true_engine_speed_rad_s: float = signal("TrueEngineSpeed")
    true_clutch_speed_rad_s: float = signal("TrueClutchSpeed")
    min_engine_speed_rad_s: float = signal("MinEngineSpeed")
    stalled: bool = signal("Stalled")


@dataclass(frozen=True, slots=True)
class HilTruthVehicle(CanMessage):
    """The vehicle's and the driver's truth (logger only)."""

    NAME: ClassVar[str] = "HIL_TruthVehicle"
    true_position_m: float = signal("TruePosition")
    wheel_held: bool = signal("WheelHeld")
    driver_phase: DriverPhase = signal("DriverPhase")
    true_friction_scale: float = signal("TrueFrictionScale")
    true_mass_kg: int = signal("TrueMass")


@dataclass(frozen=True, slots=True)
class HilTickAuth(CanMessage):
    """Cryptographic PDU of HIL_Tick (SecOC): its link; epoch, freshness and MAC are the protocol's."""

    NAME: ClassVar[str] = "HIL_TickAuth"
    link_counter: int = signal("LinkCounter")


@dataclass(frozen=True, slots=True)
class EcuEngineStatusAuth(CanMessage):
    NAME: ClassVar[str] = "ECU_EngineStatusAuth"
    link_crc: int = signal("LinkCrc")
    link_counter: int = signal("LinkCounter")


@dataclass(frozen=True, slots=True)
class PlantDrivelineAuth(CanMessage):
    NAME: ClassVar[str] = "PLANT_DrivelineAuth"
    link_crc: int = signal("LinkCrc")
    link_counter: int = signal("LinkCounter")


@dataclass(frozen=True, slots=True)
class DriverInputAuth(CanMessage):
    NAME: ClassVar[str] = "DRIVER_InputAuth"
    link_crc: int = signal("LinkCrc")
    link_counter: int = signal("LinkCounter")


@dataclass(frozen=True, slots=True)
class PlantVehicleAuth(CanMessage):
    NAME: ClassVar[str] = "PLANT_VehicleAuth"
    link_crc: int = signal("LinkCrc")
    link_counter: int = signal("LinkCounter")


@dataclass(frozen=True, slots=True)
class HilLogAckAuth(CanMessage):
    NAME: ClassVar[str] = "HIL_LogAckAuth"
    link_crc: int = signal("LinkCrc")
    link_counter: int = signal("LinkCounter")


@dataclass(frozen=True, slots=True)
class EcuChallenge(CanMessage):
    """The ECU's SecOC join (`hil.protocol.join`): its nonce; the MAC is the protocol's."""

    NAME: ClassVar[str] = "ECU_Challenge"
    nonce: int = signal("Nonce")


@dataclass(frozen=True, slots=True)
class TcuChallenge(CanMessage):
    NAME: ClassVar[str] = "TCU_Challenge"
    nonce: int = signal("Nonce")


@dataclass(frozen=True, slots=True)
class HilEpochAnswer(CanMessage):
    """The plant's answer to a join: for which node; the epoch and the MAC are the protocol's."""

    NAME: ClassVar[str] = "HIL_EpochAnswer"
    node: JoinNode = signal("Node")


#: Every typed message, by DBC message name.
MESSAGE_TYPES: dict[str, type[CanMessage]] = {
    cls.NAME: cls
    for cls in (
        HilTick,
        EcuEngineStatus,
        TcuClutchCmd,
        TcuEngineTorqueReq,
        TcuControlStatus,
        PlantDriveline,
        PlantVehicle,
        PlantCrank,
        DriverInput,
        TcuIdentStatus,
        TcuDiag,
        TcuLearnStatus,
        TcuVehicleStatus,
        HilTruth,
        HilLogAck,
        HilTruthEngine,
        HilTruthVehicle,
        HilTickAuth,
        EcuEngineStatusAuth,
        PlantDrivelineAuth,
        DriverInputAuth,
        PlantVehicleAuth,
        HilLogAckAuth,
        EcuChallenge,
        TcuChallenge,
        HilEpochAnswer,
    )
}

# Every typed message is built once per frame sent or received: the faster frozen __init__
# (`firmware_sim._frozen.quick_init`: the same fields, checks and object).
for _cls in MESSAGE_TYPES.values():
    quick_init(_cls)
