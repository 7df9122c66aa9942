"""The MPC's model of the vehicle it is in: the launch MPC (9)-(15) and its input feed-forward
for one vehicle mass, built once per mass the TCU has used (`ControlModels`).

The mass estimate (`firmware_sim.tcu.mass`) moves the model in steps of a few per cent of the
nominal mass; each step's model is the same QP (`firmware_sim.tcu.mpc`) set up with J_v of (7)
at that mass, so a change of model is a change of the QP's matrices, set up once and kept (a C
port would hold one per mass step of its range, built at start-up).
"""

from __future__ import annotations

from firmware_sim.tcu.feedforward import InputFeedForward
from firmware_sim.tcu.mpc import LaunchMpc
from firmware_sim.tcu.mpc_params import MpcPhase, MpcWeights
from firmware_sim.tcu.params import TcuParams

__all__ = ["ControlModel", "ControlModels"]


class ControlModel:
    """The MPC and the feed-forward of one vehicle mass, and the discrete model (9) as floats
    (A_d as a nested list, B_d's columns [T_e, T_fc, T_w])."""

    def __init__(self, params: TcuParams, mass_kg: float, weights: MpcWeights) -> None:
        driveline = params.driveline_params(mass_kg)
        self.mass_kg = mass_kg
        self.mpc = LaunchMpc(driveline, params.mpc, weights)
        a_d, self.b_d = self.mpc.discrete_model
        self.a_d_values = a_d.tolist()
        self.feedforward = InputFeedForward(driveline, params.mpc)


class ControlModels:
    """`get(mass_kg)`: the `ControlModel` of that mass, built at its first use."""

    def __init__(self, params: TcuParams) -> None:
        self._params = params
        self._models: dict[float, ControlModel] = {}

    def get(self, mass_kg: float) -> ControlModel:
        model = self._models.get(mass_kg)
        if model is None:
            model = ControlModel(self._params, mass_kg, self._params.weights(MpcPhase.SLIP))
            self._models[mass_kg] = model
        return model
