"""TCU node adapter around `firmware_sim.tcu.app.TcuApp`.

Inputs are the DBC messages the TCU receives (never HIL_Truth, which has no receiver); a
timed-out input is passed on as invalid and the firmware takes its safe reaction (`hil.node.wiring`).
Outputs per step: `hil.node.wiring.TcuFrames` in its order; TCU_IdentStatus every 100 ms.
"""

from __future__ import annotations

from types import MappingProxyType

from firmware_sim.tcu.app import TcuApp
from firmware_sim.tcu.params import TcuParams
from hil.node.adapters.base import Adapter, Frames, Inbox, StepContext
from hil.node.wiring import tcu_inputs_of, tcu_messages


class TcuAdapter(Adapter):
    role = "TCU"
    wait_after_tick = ("ECU_EngineStatus",)
    phase_offset_s = 0.004  # after the ECU's frame of the same step
    reactions = MappingProxyType(
        dict.fromkeys(
            ("ECU_EngineStatus", "PLANT_Driveline", "PLANT_Vehicle", "DRIVER_Input"),
            "last values bridged, FAULT if the loss lasts (torque released, clutch opened)",
        )
    )

    def __init__(self, params: TcuParams) -> None:
        self.app = TcuApp(params)

    def step(self, inbox: Inbox, ctx: StepContext) -> Frames:
        out = self.app.step(tcu_inputs_of(inbox))
        return tcu_messages(out, ctx.step_index, ctx.last_step_us, ctx.deadline_misses)
