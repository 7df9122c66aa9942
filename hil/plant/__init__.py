"""Plant physics: engine crank, dry clutch (1)-(3), driveline (4)-(8), road load, throw-out
actuator with kiss-point drift, sensors and the driver model, at a fixed 1 ms step in 10 ms
frames."""

from hil.plant.actuator import KissPointTracker, actuator_step
from hil.plant.clutch import (
    cushion_force_n,
    friction_coefficient,
    friction_radius_m,
    lock_capacity_nm,
    slip_torque_magnitude_nm,
    slip_torque_nm,
)
from hil.plant.driveline import (
    DrivelineConstants,
    DrivelineState,
    EnergyLedger,
    StepLoads,
    step_driveline,
)
from hil.plant.driver import DriverCommand, DriverModel, DriverPhase
from hil.plant.params import (
    ActuatorParams,
    ClutchParams,
    DriverParams,
    EngineParams,
    NoiseParams,
    PlantParams,
    RoadParams,
    VehicleParams,
)
from hil.plant.plant import (
    ClutchState,
    EnergyBalance,
    Plant,
    PlantInputs,
    PlantOutputs,
    PlantTruth,
)
from hil.plant.road import RoadLoad, road_load

__all__ = [
    "ActuatorParams",
    "ClutchParams",
    "ClutchState",
    "DriverCommand",
    "DriverModel",
    "DriverParams",
    "DriverPhase",
    "DrivelineConstants",
    "DrivelineState",
    "EnergyBalance",
    "EnergyLedger",
    "EngineParams",
    "KissPointTracker",
    "NoiseParams",
    "Plant",
    "PlantInputs",
    "PlantOutputs",
    "PlantParams",
    "PlantTruth",
    "RoadLoad",
    "RoadParams",
    "StepLoads",
    "VehicleParams",
    "actuator_step",
    "cushion_force_n",
    "friction_coefficient",
    "friction_radius_m",
    "lock_capacity_nm",
    "road_load",
    "slip_torque_magnitude_nm",
    "slip_torque_nm",
    "step_driveline",
]
