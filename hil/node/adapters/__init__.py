"""Node adapters: the inbox mapped to a firmware's or the plant's inputs, a step, the outputs as
typed messages (`hil.node.adapters.base.Adapter`; the mapping itself is `hil.node.wiring`)."""

from __future__ import annotations

from hil.node.adapters.base import Adapter
from hil.protocol.roles import ROLE_NAMES
from hil.scenario.load import Scenario

ROLES = ROLE_NAMES


def build_adapter(role: str, scenario: Scenario, seed: int | None = None) -> Adapter:
    """The adapter of node `role` (ecu, tcu or plant) for `scenario`; `seed` overrides run.seed."""
    if role == "ecu":
        from hil.node.adapters.ecu import EcuAdapter

        return EcuAdapter(scenario.ecu)
    if role == "tcu":
        from hil.node.adapters.tcu import TcuAdapter

        return TcuAdapter(scenario.tcu)
    if role == "plant":
        from hil.node.adapters.plant import PlantAdapter

        run = scenario.run
        return PlantAdapter(
            scenario.plant_params(), run.seed if seed is None else seed, run.duration_s
        )
    raise ValueError(f"unknown node role {role!r}; expected one of {', '.join(ROLES)}")
