"""What every run shares: its result (`RunResult`) and what it writes before its first step
(``provenance.json`` and the copy of the DBC)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from firmware_sim.timebase import STEP_S
from hil.node.bus import NodeBus
from hil.protocol import Protocol
from hil.protocol.roles import ROLE_NAMES
from hil.run.keys import RunAuth
from hil.runfolder import provenance
from hil.runfolder.dbc import keep_dbc, protocol_record
from hil.transport.spec import BusSpec

__all__ = ["ROLES_START_ORDER", "RunResult", "closing_bus", "record_provenance"]

ROLES_START_ORDER = ROLE_NAMES  # followers first, the master last

B = TypeVar("B", bound=NodeBus)


@dataclass
class RunResult:
    """What a run did: steps simulated, frames recorded, the loop's wall time (from the plant's
    first tick: the nodes' start-up and the plant's listen before it are not the loop's), the
    nodes' statistics."""

    run_dir: Path
    steps: int
    frames: int
    wall_s: float
    nodes: dict[str, dict[str, Any]]

    @property
    def realtime_factor(self) -> float:
        return self.steps * STEP_S / self.wall_s if self.wall_s > 0 else float("inf")


def record_provenance(
    run_dir: Path, kind: str, clock: str, bus: BusSpec, auth: RunAuth, protocol: Protocol
) -> AbstractContextManager[dict[str, Any]]:
    """``provenance.json`` of the run (`hil.runfolder.provenance.recording`), authentication and the
    protocol version included; the run folder keeps a copy of the DBC (`hil.runfolder.dbc`)."""
    keep_dbc(run_dir, protocol)
    return provenance.recording(
        run_dir,
        kind=kind,
        clock=clock,
        bus=bus,
        authentication=auth.provenance,
        protocol=protocol_record(protocol),
    )


@contextmanager
def closing_bus(bus: B) -> Iterator[B]:
    """`bus` itself, shut down on the way out."""
    try:
        yield bus
    finally:
        bus.shutdown()
