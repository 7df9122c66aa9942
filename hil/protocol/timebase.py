"""The rig's time base on the bus: the tick (`TICK`, the plant's HIL_Tick, one per step) and
its period, the one step of every node (`STEP_S`, defined in `firmware_sim.timebase`)."""

from firmware_sim.timebase import STEP_S

__all__ = ["STEP_S", "TICK"]

TICK = "HIL_Tick"
"""The name of the tick message in the DBC: every node's step follows it."""
