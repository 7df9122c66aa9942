"""The fault record of a run: every injected event (`FaultLog`), written as ``faults.jsonl``.

One JSON line per event: ``t_s`` (simulated time in ``hil sim`` and lockstep, the node's wall
time in realtime), ``step``, ``kind``, ``target`` (`FaultSpec.where`), ``fault`` (its canonical
text), ``node`` (where it acted), ``frame`` (``{"id", "data"}`` or null) and, for a frame kept
off the wire, ``gap``: the message (the log audit's `injected_gap_steps`). A process run writes
one file per node (``nodes/<role>.faults.jsonl``); `merged` puts them in one order, the same as
``hil sim``'s.

A record is held in fixed memory (`EventSpool`): beyond `SPILL_EVENTS` events it goes to a
temporary file as it grows, so a flood's hundred thousand events a second cost disk and CPU,
not memory; `write_events` merges the places' records into ``faults.jsonl`` line by line.
"""

from __future__ import annotations

import heapq
import json
import tempfile
import threading
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import can

from hil.faults.spec import FaultSpec

ROLE_ORDER = ("plant", "ecu", "tcu", "recorder", "wire")
FILE = "faults.jsonl"
SPECS_FILE = "faults.json"
"""The run's faults (canonical text and fields), written when the run starts."""
SPILL_EVENTS = 4096
"""Events an `EventSpool` holds in memory before it writes them to its file."""

Entry = tuple[int, str | None, str]
"""An event of a record: its step, its node (the place it acted) and its JSON line."""


def frame_dict(msg: can.Message | None) -> dict[str, Any] | None:
    if msg is None:
        return None
    return {"id": msg.arbitration_id, "data": bytes(msg.data).hex()}


class EventSpool:
    """The events of one record in the order they came, in fixed memory: the newest up to
    `SPILL_EVENTS` in a list, the others in a temporary file of its own (gone with the spool). Thread-safe: the gateway's two directions share one."""

    def __init__(self) -> None:
        self._entries: list[Entry] = []
        self._file: IO[str] | None = None
        self._count = 0
        self._last: tuple[int, str | None] | None = None
        self.in_step_order = True
        """Whether the events are of one node and every one's step is at least its
        predecessor's (then `merged` streams it)."""
        self._lock = threading.Lock()

    def append(self, event: dict[str, Any]) -> None:
        self.append_line(int(event.get("step", 0)), event.get("node"), json.dumps(event))

    def append_line(self, step: int, node: str | None, line: str) -> None:
        """An event given as its JSON line (with its step and node, read from it)."""
        with self._lock:
            last = self._last
            if last is not None and (step < last[0] or node != last[1]):
                self.in_step_order = False
            self._last = (step, node)
            self._count += 1
            self._entries.append((step, node, line))
            if len(self._entries) >= SPILL_EVENTS:
                self._spill()

    def _spill(self) -> None:
        if self._file is None:
            self._file = tempfile.TemporaryFile("w+", encoding="utf-8")  # noqa: SIM115
        self._file.writelines(
            f"{step}\t{node or ''}\t{line}\n" for step, node, line in self._entries
        )
        self._entries = []

    def __len__(self) -> int:
        return self._count

    def entries(self) -> Iterator[Entry]:
        """Every event, in its order (the spooled ones read back from the file): read once
        the record is complete (the end of the run), a reading at a time."""
        with self._lock:
            held, spooled = list(self._entries), self._file
        if spooled is not None:
            spooled.flush()
            spooled.seek(0)
            try:
                for row in spooled:
                    step, node, line = row.rstrip("\n").split("\t", 2)
                    yield int(step), node or None, line
            finally:
                spooled.seek(0, 2)  # appends go on at the end
        yield from held

    def __iter__(self) -> Iterator[dict[str, Any]]:
        """Every event as its dict (`entries`)."""
        return (json.loads(line) for _, _, line in self.entries())


class FaultLog:
    """The events of the faults acting at one place (`node`: ecu, tcu, plant, recorder, wire),
    in an `EventSpool` (`events`)."""

    def __init__(self, node: str) -> None:
        self.node = node
        self.events = EventSpool()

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
        self.events.append_line(step, self.node, json.dumps(event))

    def write(self, path: Path) -> None:
        with path.open("w") as out:
            out.writelines(line + "\n" for _, _, line in self.events.entries())


Source = EventSpool | Sequence[dict[str, Any]]
"""A place's events: its record, or events as dicts (a hook's records)."""


def _entries(source: Source) -> Iterator[Entry]:
    if isinstance(source, EventSpool):
        return source.entries()
    return ((int(e.get("step", 0)), e.get("node"), json.dumps(e)) for e in source)


def merged(sources: Sequence[Source]) -> Iterator[str]:
    """The JSON lines of several places' events in one deterministic order: by step, place
    (`ROLE_ORDER`), then as recorded. Streamed: a record of one place in step order (a
    `FaultLog`'s, as a run makes it) is read once, in step with the others; any other source
    is sorted first."""
    rank: dict[str | None, int] = {r: i for i, r in enumerate(ROLE_ORDER)}

    def keyed(i: int, source: Source) -> Iterator[tuple[int, int, int, int, str]]:
        tagged = (
            (step, rank.get(node, len(rank)), i, j, line)
            for j, (step, node, line) in enumerate(_entries(source))
        )
        if isinstance(source, EventSpool) and source.in_step_order:
            return tagged
        return iter(sorted(tagged, key=lambda t: t[:4]))

    streams = [keyed(i, source) for i, source in enumerate(sources)]
    return (t[-1] for t in heapq.merge(*streams))  # (step, place, i, j) is unique: no line compared


def write_events(path: Path, sources: Sequence[Source]) -> None:
    """``faults.jsonl`` of the places' events (`merged`), written as it is merged."""
    with path.open("w") as out:
        out.writelines(line + "\n" for line in merged(sources))


def iter_events(path: Path) -> Iterator[dict[str, Any]]:
    """The events of a fault record file one by one (none for a missing file)."""
    if not path.is_file():
        return
    with path.open() as lines:
        for line in lines:
            if line.strip():
                yield json.loads(line)


def spool_file(path: Path) -> EventSpool:
    """A fault record file (a node's ``nodes/<role>.faults.jsonl``) as an `EventSpool`."""
    spool = EventSpool()
    if path.is_file():
        with path.open() as lines:
            for line in lines:
                if line.strip():
                    event = json.loads(line)
                    spool.append_line(
                        int(event.get("step", 0)), event.get("node"), line.rstrip("\n")
                    )
    return spool


def write_specs(run_dir: Path, specs: Iterable[FaultSpec]) -> None:
    data = [{"fault": s.text, **s.as_dict()} for s in specs]
    (run_dir / SPECS_FILE).write_text(json.dumps(data, indent=2) + "\n")
