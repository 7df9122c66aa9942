"""Plant node adapter around `hil.plant` (the driver model lives inside the plant).

Each step: advance the physics 10 ms with the latest ECU torque and TCU command, then sample
the sensors and send them with the driver inputs and the truth frame (`hil.node.wiring`). A timed-out
engine status is a fuel cut (0 Nm); a timed-out clutch command puts the actuator in limp home
(`ActuatorParams.limp_home`: it opens the clutch at its limp-home rate, or holds the command).
"""

from __future__ import annotations

from hil.node.adapters.base import STEP_S, Adapter, Frames, Inbox, StepContext
from hil.node.wiring import limp_home_ramp, plant_frames, plant_inputs_of
from hil.plant.params import LimpHome, PlantParams
from hil.plant.plant import Plant, PlantInputs


def plant_reactions(params: PlantParams) -> dict[str, str]:
    """What the plant does when an input times out (for the console and the report)."""
    act = params.actuator
    if act.limp_home is LimpHome.OPEN:
        clutch = f"actuator limp home: clutch opening at {act.limp_home_rate_mm_s:g} mm/s"
    else:
        clutch = "actuator limp home: last command held"
    return {"ECU_EngineStatus": "fuel cut: 0 Nm engine torque", "TCU_ClutchCmd": clutch}


class PlantAdapter(Adapter):
    role = "PLANT"
    replies = ("ECU_EngineStatus", "TCU_ClutchCmd")

    def __init__(self, params: PlantParams, seed: int, duration_s: float) -> None:
        self.plant = Plant(params, seed)
        self.n_steps = int(round(duration_s / STEP_S))
        self._held = PlantInputs(0.0, params.actuator.initial_position_mm)
        self._limp_home = limp_home_ramp(params.actuator, params.frame_s)
        self.reactions = plant_reactions(params)

    def finished(self, step_index: int) -> bool:
        return step_index >= self.n_steps

    def step(self, inbox: Inbox, ctx: StepContext) -> Frames:
        if ctx.step_index > 0:
            self._held = plant_inputs_of(inbox, self._held, self._limp_home)
            self.plant.advance(self._held)
        return list(plant_frames(self.plant.sample()))
