"""Plant node adapter around `hil.plant` (the driver model lives inside the plant).

Each step: advance the physics 10 ms with the latest ECU torque and TCU command (held when they
time out: the last command, within the actuator's limits), then sample the sensors and send
them with the driver inputs and the truth frame (`hil.wiring`).
"""

from __future__ import annotations

from hil.adapters.base import STEP_S, Adapter, Frames, Inbox, StepContext
from hil.plant.params import PlantParams
from hil.plant.plant import Plant, PlantInputs
from hil.wiring import plant_frames, plant_inputs_of


class PlantAdapter(Adapter):
    role = "PLANT"
    replies = ("ECU_EngineStatus", "TCU_ClutchCmd")

    def __init__(self, params: PlantParams, seed: int, duration_s: float) -> None:
        self.plant = Plant(params, seed)
        self.n_steps = int(round(duration_s / STEP_S))
        self._held = PlantInputs(0.0, params.actuator.initial_position_mm)

    def finished(self, step_index: int) -> bool:
        return step_index >= self.n_steps

    def step(self, inbox: Inbox, ctx: StepContext) -> Frames:
        if ctx.step_index > 0:
            self._held = plant_inputs_of(inbox, self._held)
            self.plant.advance(self._held)
        return list(plant_frames(self.plant.sample()))
