"""The ``[openloop]`` section of a scenario: the scripted throw-out ramp and the engine-torque
source of the open-loop launch (`hil.run.openloop`)."""

from __future__ import annotations

from dataclasses import dataclass

from firmware_sim._checks import (
    require,
    require_fields_finite,
    require_positive,
    require_ranges,
    with_ranges,
)

__all__ = ["ENGINE_TORQUE_SOURCES", "OpenLoopParams"]

ENGINE_TORQUE_SOURCES = ("ecu", "constant")


@with_ranges(
    {
        "start_mm": (0.0, 50.0),
        "ramp_rate_mm_s": (0.01, 1000.0),
        "end_mm": (0.0, 50.0),
        "open_mm": (0.0, 50.0),
        "engine_torque_nm": (-1000.0, 5000.0),
    }
)
@dataclass(frozen=True)
class OpenLoopParams:
    """Scripted throw-out ramp and engine-torque source of the open-loop launch."""

    start_mm: float = 4.2
    ramp_rate_mm_s: float = 1.6
    end_mm: float = 10.0
    open_mm: float = 0.0
    engine_torque: str = "ecu"
    engine_torque_nm: float = 0.0

    def __post_init__(self) -> None:
        require_ranges(self)
        require_fields_finite(self)
        require_positive("OpenLoopParams.ramp_rate_mm_s", self.ramp_rate_mm_s)
        require(
            self.engine_torque in ENGINE_TORQUE_SOURCES,
            "OpenLoopParams.engine_torque",
            self.engine_torque,
            f"be one of {ENGINE_TORQUE_SOURCES}",
        )

    def command_mm(self, launch_request: bool, time_since_request_s: float) -> float:
        if not launch_request:
            return self.open_mm
        return min(self.start_mm + self.ramp_rate_mm_s * time_since_request_s, self.end_mm)
