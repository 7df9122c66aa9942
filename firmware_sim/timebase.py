"""The one time base: every firmware task, the plant's frame and the rig's tick run at STEP_S.

The firmware's parameters (`TcuParams.dt_s`, `MpcParams.dt_s`, `EcuParams.dt_s`) default to it
and a scenario that sets them to anything else is refused (`hil.scenario.load`): a firmware
discretised at another step than the one it is called at is silently wrong. A C port has it as
``#define STEP_MS 10``.
"""

STEP_S = 0.01
"""The step period in seconds (10 ms: the HIL_Tick cycle of the DBC)."""
