"""Typed inputs and outputs of one 10 ms TCU step (`TcuApp.step`). No CAN here.

The enumerations are the DBC's value tables of `firmware_sim.values` (re-exported here), so a
node adapter can put them on the bus unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_sim._frozen import quick_init
from firmware_sim.values import (
    FaultCode,
    IdentStatus,
    LearnState,
    QpStatus,
    TcuState,
    TorqueRequestMode,
)

__all__ = [
    "FaultCode",
    "IdentStatus",
    "LearnState",
    "QpStatus",
    "TcuInputs",
    "TcuOutputs",
    "TcuState",
    "TorqueRequestMode",
]


@quick_init
@dataclass(frozen=True)
class TcuInputs:
    """Everything the TCU reads in one step. `*_valid` is False when that input timed out;
    `*_fresh` is False when no new frame of it came since the last step (its values are then
    the last frame's again, the COM layer's update bit cleared): the firmware bridges such a
    sample with its own models instead of taking the old values as a new measurement."""

    engine_torque_nm: float
    """Actual engine torque reported by the ECU (applied over the coming 10 ms)."""
    engine_speed_rad_s: float
    driver_torque_demand_nm: float
    clutch_speed_rad_s: float
    wheel_speed_rad_s: float
    throwout_pos_mm: float
    """Measured throwout-bearing position."""
    vehicle_speed_m_s: float
    load_torque_nm: float
    """Wheel load torque T_w of (8), the MPC's measured disturbance."""
    road_slope_rad: float
    accel_pedal_pct: float
    brake_pedal_pct: float
    launch_request: bool
    ecu_valid: bool = True
    driveline_valid: bool = True
    vehicle_valid: bool = True
    driver_valid: bool = True
    ecu_fresh: bool = True
    driveline_fresh: bool = True


@quick_init
@dataclass(frozen=True)
class TcuOutputs:
    """Everything the TCU produces in one step (commands, status, diagnostics)."""

    state: TcuState
    throwout_cmd_mm: float
    clutch_torque_setpoint_nm: float
    torque_request_nm: float
    torque_request_mode: TorqueRequestMode
    clutch_torque_estimate_nm: float
    engine_speed_ref_rad_s: float
    clutch_speed_ref_rad_s: float
    kisspoint_estimate_mm: float
    ident_status: IdentStatus
    ident_iterations: int
    """Trust-region iterations of the latest identification slot."""
    ident_residual_rms_nm: float
    ident_window_samples: int
    ident_slots: int
    """Identification slots run since start."""
    qp_status: QpStatus
    qp_iterations: int
    slack: float
    fault: FaultCode
    fault_ecu_timeout: bool
    fault_plant_timeout: bool
    fault_driver_timeout: bool
    fault_qp_fallback: bool
    fault_stall_risk: bool
    learn_state: LearnState = LearnState.NOT_LEARNED
    """The standstill learning (`firmware_sim.tcu.learning`)."""
    kisspoint_used_mm: float = 0.0
    """The kiss point the clutch map inverse uses (the estimate, slew-limited) [mm]."""
    friction_scale: float = 1.0
    """The identified friction scale s = mu / mu_nominal of the clutch map [-]."""
    kisspoint_std_mm: float = 0.0
    """Quality of the kiss point in use: the Gauss-Newton standard deviation of its fit [mm]."""
    learn_count: int = 0
    """Standstill learnings completed since start."""
    vehicle_mass_kg: float = 0.0
    """The vehicle-mass estimate (`firmware_sim.tcu.mass`) [kg]."""
    vehicle_mass_std_kg: float = 0.0
    """Its standard deviation [kg]."""
    model_mass_kg: float = 0.0
    """The vehicle mass of the MPC's model now [kg]."""
    mass_windows: int = 0
    """The mass estimator's windows used since start."""
