"""The fault record of a run: every injected event (`FaultLog`), written as ``faults.jsonl``.

One JSON line per event: ``t_s`` (simulated time in ``hil sim`` and lockstep, the node's wall
time in realtime), ``step``, ``kind``, ``target`` (`FaultSpec.where`), ``fault`` (its canonical
text), ``node`` (where it acted), ``frame`` (``{"id", "data"}`` or null) and, for a frame kept
off the wire, ``gap``: the message (the log audit's `injected_gap_steps`). A process run writes
one file per node (``nodes/<role>.faults.jsonl``); `merge` puts them in one order, the same as
``hil sim``'s.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import can

from hil.faults.spec import FaultSpec

ROLE_ORDER = ("plant", "ecu", "tcu", "recorder", "wire")
FILE = "faults.jsonl"
SPECS_FILE = "faults.json"
"""The run's faults (canonical text and fields), written when the run starts."""


def frame_dict(msg: can.Message | None) -> dict[str, Any] | None:
    if msg is None:
        return None
    return {"id": msg.arbitration_id, "data": bytes(msg.data).hex()}


class FaultLog:
    """The events of the faults acting at one place (`node`: ecu, tcu, plant, recorder, wire)."""

    def __init__(self, node: str) -> None:
        self.node = node
        self.events: list[dict[str, Any]] = []

    def add(
        self,
        spec: FaultSpec,
        step: int,
        t_s: float,
        frame: can.Message | None = None,
        *,
        gap: str | None = None,
        **extra: Any,
    ) -> None:
        event = {
            "t_s": round(t_s, 6),
            "step": step,
            "kind": spec.kind,
            "target": spec.where,
            "fault": spec.text,
            "node": self.node,
            "frame": frame_dict(frame),
        }
        if gap is not None:
            event["gap"] = gap
        event.update(extra)
        self.events.append(event)

    def write(self, path: Path) -> None:
        path.write_text("".join(json.dumps(e) + "\n" for e in self.events))


def merge(event_lists: Iterable[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Events of several places in one deterministic order: by step, place, then as recorded."""
    rank: dict[str | None, int] = {r: i for i, r in enumerate(ROLE_ORDER)}
    tagged = [
        (e.get("step", 0), rank.get(e.get("node"), len(rank)), i, j, e)
        for i, events in enumerate(event_lists)
        for j, e in enumerate(events)
    ]
    return [t[-1] for t in sorted(tagged, key=lambda t: t[:4])]


def write_events(path: Path, events: list[dict[str, Any]]) -> None:
    path.write_text("".join(json.dumps(e) + "\n" for e in events))


def read_events(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def write_specs(run_dir: Path, specs: Iterable[FaultSpec]) -> None:
    data = [{"fault": s.text, **s.as_dict()} for s in specs]
    (run_dir / SPECS_FILE).write_text(json.dumps(data, indent=2) + "\n")
