"""The DBC's value tables shared by both firmwares (what a generated C header would hold).

One definition of every enumerated signal value: the numbers are those of the `VAL_` tables
of `dbc/clutch_hil.dbc`, so a node adapter puts them on the bus unchanged and a decoder reads
them back with `Enum(value)`. Every firmware module imports them from here.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["FaultCode", "IdentStatus", "LearnState", "QpStatus", "TcuState", "TorqueRequestMode"]


class TcuState(IntEnum):
    """Launch supervisor state (TCU_ClutchCmd.TcuState)."""

    IDLE = 0
    LAUNCH = 1  # slip phase: MPC tracks the engine and clutch speed references
    LOCKUP = 2  # slip and its derivative driven to zero together (no-lurch lock-up)
    ENGAGED = 3  # locked: clutch closed, torque handed back to the driver
    OPENING = 4  # clutch being opened (driver braking to a stop, launch aborted)
    FAULT = 5  # an input is missing: torque request released, clutch to a safe position
    LEARNING = 6  # standing, wheel held: the bearing probes the kiss point and the friction


class TorqueRequestMode(IntEnum):
    """How the ECU treats the TCU's torque request (TCU_EngineTorqueReq.RequestMode)."""

    NONE = 0  # no request: the driver's demand
    OVERRIDE = 1  # the request replaces the driver's demand
    LIMIT = 2  # the request is a maximum: min(driver demand, request)


class QpStatus(IntEnum):
    """Outcome of one MPC step (TCU_Diag.QpStatus)."""

    OPTIMAL = 0
    INACCURATE_FALLBACK = 1  # solved inaccurate, iteration or time limit, non-finite solution
    INFEASIBLE_FALLBACK = 2  # OSQP reported primal or dual infeasibility
    NOT_RUN = 3  # the MPC does not run in this state
    ERROR = 4  # any other solver outcome, or non-finite data given to the MPC

    @property
    def is_fallback(self) -> bool:
        """The MPC ran but its move is the safe fallback, not the optimum."""
        return self in (QpStatus.INACCURATE_FALLBACK, QpStatus.INFEASIBLE_FALLBACK, QpStatus.ERROR)


class IdentStatus(IntEnum):
    """Outcome of one kiss-point identification run (TCU_IdentStatus.IdentStatus)."""

    NO_DATA = 0
    CONVERGED = 1
    MAX_ITERATIONS = 2
    INSUFFICIENT_EXCITATION = 3
    FAILED = 4

    @property
    def updates_estimate(self) -> bool:
        """True when the run's estimate replaces the previous one (objective decreased)."""
        return self in (IdentStatus.CONVERGED, IdentStatus.MAX_ITERATIONS)


class FaultCode(IntEnum):
    """Most severe active TCU fault (TCU_Diag.FaultCode), most severe first after NONE."""

    NONE = 0
    ECU_TIMEOUT = 1
    PLANT_TIMEOUT = 2
    DRIVER_TIMEOUT = 3
    QP_FAILURE = 4
    STALL_RISK = 5
    INPUT_REJECTED = 6
    INTERNAL = 7
    ACTUATOR_TRACKING = 8  # the measured bearing position does not follow the command
    DRAG = 9  # the clutch transmits torque at standstill with the bearing below its kiss point


class LearnState(IntEnum):
    """The standstill learning of the clutch (TCU_LearnStatus.LearnState)."""

    NOT_LEARNED = 0  # since key-on nothing learned: the stored kiss point, the bearing parked
    LEARNING = 1  # the bearing probes the clutch at standstill
    LEARNED = 2  # the last learning converged: kiss point and friction of this stop
    INTERRUPTED = 3  # a launch request ended the learning: its best estimate is used
    FAILED = 4  # the last learning found no usable contact (estimate kept)
    DRAG = 5  # drag at standstill: the clutch is opened, a re-learning follows
