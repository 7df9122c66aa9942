"""Value tables of the rig's own signals (the firmware's are in `firmware_sim`), as on the bus:
each is checked against its DBC ``VAL_`` table when the protocol loads. Pure enumerations, so
the message layer imports them without the plant."""

from __future__ import annotations

from enum import IntEnum


class ClutchState(IntEnum):
    """DBC HIL_Truth.ClutchState (the plant's truth)."""

    OPEN = 0  # no contact: bearing at or below the kiss-point, no torque
    SLIPPING = 1
    LOCKED = 2


class RunState(IntEnum):
    """DBC HIL_Tick.RunState."""

    RUNNING = 0
    FINISHED = 1


class DriverPhase(IntEnum):
    """DBC HIL_TruthVehicle.DriverPhase: the plant's driver model (`hil.plant.driver`)."""

    WAIT = 0  # before the first launch, brake held at brake_hold_pct
    LAUNCH = 1  # accelerator ramp, brake release, launch request raised
    BRAKE = 2  # accelerator released, braking to a stop
    STANDSTILL = 3  # standing with the brake held, before the next launch


class JoinNode(IntEnum):
    """DBC HIL_EpochAnswer.Node: the follower a SecOC join answer is for (`hil.protocol.join`)."""

    ECU = 1
    TCU = 2
