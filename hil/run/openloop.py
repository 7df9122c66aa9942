"""Open-loop launch: the plant driven by a scripted throw-out ramp, no TCU (tests and demo).

The script: while the driver's launch request is up, the bearing command starts at
``start_mm`` and ramps at ``ramp_rate_mm_s`` to ``end_mm``; while it is down the command is
``open_mm`` (clutch open). The engine torque is either the ECU firmware's actual torque from
the driver's pedal (``engine_torque = "ecu"``, no TCU request) or a constant
(``engine_torque = "constant"``, ``engine_torque_nm``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, is_dataclass
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

from firmware_sim._checks import require_positive
from firmware_sim.ecu import EcuFirmware, EcuInputs, EcuParams
from hil.plant.params import PlantParams
from hil.plant.plant import Plant, PlantInputs, PlantOutputs
from hil.scenario.openloop import OpenLoopParams

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

    from hil.scenario.load import Scenario


@dataclass(frozen=True)
class OpenLoopResult:
    """Traces (one entry per frame, at the frame start) and a summary of the run."""

    traces: dict[str, np.ndarray]
    outputs: list[PlantOutputs]
    final: PlantOutputs
    """The plant's outputs after the last frame."""

    @property
    def stalled(self) -> bool:
        return self.final.truth.stalled

    @property
    def first_stall_time_s(self) -> float:
        return self.final.truth.first_stall_time_s

    def lockup_times_s(self) -> np.ndarray:
        """Frame times at which the clutch state became LOCKED."""
        locked = self.traces["true_clutch_state"] == 2
        rises = np.flatnonzero(locked[1:] & ~locked[:-1]) + 1
        return self.traces["time_s"][rises]


def _flatten(prefix: str, obj: DataclassInstance, out: dict[str, object]) -> None:
    for f in fields(obj):
        v = getattr(obj, f.name)
        if is_dataclass(v) and not isinstance(v, type):
            sub = "energy_" if f.name == "energy" else f"{f.name}_"
            _flatten(prefix + sub if prefix else sub, v, out)
            for prop in ("losses_j", "residual_j"):
                if hasattr(v, prop):
                    out[(prefix + sub if prefix else sub) + prop] = getattr(v, prop)
        elif isinstance(v, Enum):
            out[prefix + f.name] = int(v.value)
        else:
            out[prefix + f.name] = v


def outputs_to_traces(outputs: Sequence[PlantOutputs]) -> dict[str, np.ndarray]:
    """Stack plant outputs into arrays: measured fields by name, truth fields as ``true_*``,
    energy terms as ``true_energy_*`` (enums as ints, flags as bools)."""
    if not outputs:
        raise ValueError("outputs: need at least one PlantOutputs")
    rows = []
    for o in outputs:
        row: dict[str, object] = {}
        for f in fields(o):
            v = getattr(o, f.name)
            if f.name == "truth":
                _flatten("true_", v, row)
            else:
                row[f.name] = v
        rows.append(row)
    return {key: np.asarray([r[key] for r in rows]) for key in rows[0]}


def run_open_loop_params(
    plant_params: PlantParams,
    *,
    seed: int,
    duration_s: float,
    openloop: OpenLoopParams | None = None,
    ecu_params: EcuParams | None = None,
) -> OpenLoopResult:
    """Run the open-loop launch on explicit parameter sets."""
    require_positive("duration_s", duration_s)
    ol = openloop if openloop is not None else OpenLoopParams()
    plant = Plant(plant_params, seed)
    ecu = EcuFirmware(ecu_params) if ol.engine_torque == "ecu" else None
    n_frames = round(duration_s / plant_params.frame_s)
    outputs: list[PlantOutputs] = []
    ecu_torque = np.empty(n_frames)
    ecu_idle = np.zeros(n_frames, dtype=bool)
    commands = np.empty(n_frames)
    request_start = None
    for k in range(n_frames):
        out = plant.sample()
        outputs.append(out)
        if ecu is not None:
            e = ecu.step(
                EcuInputs(
                    engine_speed_rad_s=out.crank_speed_rad_s, accel_pedal_pct=out.accel_pedal_pct
                )
            )
            te = e.engine_torque_actual_nm
            ecu_idle[k] = e.idle_active
        else:
            te = ol.engine_torque_nm
        if out.launch_request:
            if request_start is None:
                request_start = out.time_s
        else:
            request_start = None
        cmd = ol.command_mm(
            out.launch_request, 0.0 if request_start is None else out.time_s - request_start
        )
        ecu_torque[k] = te
        commands[k] = cmd
        plant.advance(PlantInputs(engine_torque_nm=te, throwout_cmd_mm=cmd))
    traces = outputs_to_traces(outputs)
    traces["engine_torque_cmd_nm"] = ecu_torque
    traces["ecu_idle_active"] = ecu_idle
    traces["throwout_cmd_mm"] = commands
    return OpenLoopResult(traces=traces, outputs=outputs, final=plant.sample())


def run_open_loop(
    scenario: Scenario, *, duration_s: float | None = None, seed: int | None = None
) -> OpenLoopResult:
    """Run the open-loop launch of a scenario (load it with `hil.scenario.load.load_scenario`).

    The ramp and torque source come from the scenario's ``[openloop]`` section; ``duration_s``
    and ``seed`` default to its ``[run]`` section.
    """
    return run_open_loop_params(
        scenario.plant_params(),
        seed=scenario.run.seed if seed is None else seed,
        duration_s=scenario.run.duration_s if duration_s is None else duration_s,
        openloop=scenario.openloop,
        ecu_params=scenario.ecu,
    )
