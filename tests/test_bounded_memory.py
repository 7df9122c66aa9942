"""What a run keeps per step, per frame or per fault event is bounded: step times as streaming
aggregates, a node's events capped, the fault record spooled to a file, the recorder's
verdicts judged without keeping the frames, the log audit's ticks and held frames in fixed
memory. (The peak memory of an hour's run is `make bench`'s ``peak_rss_mb_1h``, never a test.)"""

from __future__ import annotations

import gc
import json
import random
import weakref

import can
import numpy as np
import pytest

from hil.analysis.audit import PENDING_LIMIT, LogAudit, StepTracker
from hil.faults import parse_fault
from hil.faults import record as fault_record
from hil.faults.record import EventSpool, FaultLog, merged, write_events
from hil.node.runtime import EVENTS_KEPT, NodeStats
from hil.node.timing import StepTimes
from hil.protocol import Sender
from hil.protocol.messages import HilTick
from hil.protocol.secoc import derive_keys
from hil.protocol.values import RunState
from hil.run.keys import RunAuth
from hil.run.verdicts import judging

TEST_AUTH = RunAuth(derive_keys(bytes(range(16))), 0x5EC0C, "test key")


def test_step_times_are_exact_up_to_their_capacity_and_within_half_a_percent_beyond() -> None:
    rng = np.random.default_rng(7)
    values = rng.lognormal(mean=6.0, sigma=0.6, size=5000)  # step times around 400 us
    times = StepTimes(capacity=1000)
    sizes = (times._exact.nbytes, times._bins.nbytes)
    for v in values[:1000]:
        times.add(float(v))
    assert times.summary() == {
        "p50": float(np.percentile(values[:1000], 50)),
        "p99": float(np.percentile(values[:1000], 99)),
        "max": float(values[:1000].max()),
    }
    for v in values[1000:]:
        times.add(float(v))
    assert (times._exact.nbytes, times._bins.nbytes) == sizes, "no memory per step"
    assert times.count == 5000
    for q in (50, 99):
        assert times.percentile(q) == pytest.approx(np.percentile(values, q), rel=0.006), q
    assert times.summary()["max"] == float(values.max())
    assert StepTimes().summary() == {"p50": None, "p99": None, "max": None}
    with pytest.raises(ValueError, match="capacity"):
        StepTimes(capacity=0)


def test_a_node_keeps_its_first_events_and_counts_all() -> None:
    stats = NodeStats("TCU", "lockstep")
    for k in range(EVENTS_KEPT + 25):
        stats.event({"t_s": k * 0.01, "event": "timeout", "message": "PLANT_Driveline"})
    assert len(stats.events) == EVENTS_KEPT and stats.events_total == EVENTS_KEPT + 25
    assert stats.events[-1]["t_s"] == (EVENTS_KEPT - 1) * 0.01, "the first ones, in order"


def _old_merge(event_lists: list[list[dict]]) -> list[dict]:
    """The fault record's order as it was defined (everything in memory, sorted)."""
    rank = {r: i for i, r in enumerate(fault_record.ROLE_ORDER)}
    tagged = [
        (e.get("step", 0), rank.get(e.get("node"), len(rank)), i, j, e)
        for i, events in enumerate(event_lists)
        for j, e in enumerate(events)
    ]
    return [t[-1] for t in sorted(tagged, key=lambda t: t[:4])]


def test_a_fault_record_spools_to_a_file_and_merges_in_the_defined_order(
    tmp_path, monkeypatch
) -> None:
    monkeypatch.setattr(fault_record, "SPILL_EVENTS", 16)
    flood = parse_fault("flood:id=0x050,rate_hz=100000")
    drop = parse_fault("drop:target=tcu,rate=0.5,seed=3")
    recorder, tcu = FaultLog("recorder"), FaultLog("tcu")
    frame = can.Message(arbitration_id=0x050, data=bytes(8), is_extended_id=False)
    rng = random.Random(5)
    for step in range(40):
        for _ in range(rng.randrange(0, 7)):
            recorder.add(flood, step, step * 0.01 + 5e-4, frame)
        if rng.random() < 0.4:
            tcu.add(drop, step, step * 0.01, frame, gap="PLANT_Driveline")
    assert len(recorder.events._entries) < 16, "the spooled events are not in memory"
    assert recorder.events.in_step_order and len(recorder.events) > 16
    # a source of several places out of step order (a hook's records) is sorted first
    hooks = EventSpool()
    for step, node in ((7, "tcu"), (3, "ecu"), (7, "plant"), (3, "recorder"), (12, "ecu")):
        hooks.append({"step": step, "node": node, "kind": "hook"})
    assert not hooks.in_step_order
    lists = [list(spool) for spool in (recorder.events, tcu.events, hooks)]
    expected = _old_merge(lists)
    assert [json.loads(line) for line in merged([recorder.events, tcu.events, hooks])] == expected
    write_events(tmp_path / "faults.jsonl", [recorder.events, tcu.events, hooks])
    text = (tmp_path / "faults.jsonl").read_text()
    assert text == "".join(json.dumps(e) + "\n" for e in expected)
    recorder.write(tmp_path / "recorder.jsonl")  # a node's own file: its events as they came
    rows = (tmp_path / "recorder.jsonl").read_text().splitlines()
    assert [json.loads(r) for r in rows] == lists[0]


def test_the_recorders_verdicts_keep_no_frame(protocol) -> None:
    """`hil sim`'s recorder judges each frame as it records it: the frames are not kept."""
    recorded: list[int] = []
    record, write = judging(lambda m: recorded.append(m.arbitration_id), protocol, TEST_AUTH, {})
    assert write is not None
    sender = Sender(protocol)
    refs = []
    for k in range(50):
        for frame in sender.frames(HilTick(k, RunState.RUNNING, 7)):
            refs.append(weakref.ref(frame))
            record(frame)
    del frame
    gc.collect()
    assert len(recorded) == len(refs) and not any(r() is not None for r in refs)


def _ticks(protocol, steps: list[int]) -> list[tuple[int, bytes]]:
    sender = Sender(protocol)
    fid = protocol.spec(HilTick.NAME).frame_id
    out = []
    for k in steps:
        (frame,) = sender.frames(HilTick(k, RunState.RUNNING, 7))
        out.append((fid, bytes(frame.data)))
    return out


def test_the_log_audit_keeps_its_ticks_in_fixed_memory(protocol) -> None:
    steps = [k for k in range(3000) if not 1000 <= k < 1004 and k != 2500]
    audit = LogAudit(protocol, first_step=0)
    for fid, data in _ticks(protocol, steps):
        audit.add(fid, data, None)
    ticks = audit._ticks
    assert not any(isinstance(v, (list, set, dict)) and len(v) > 2 for v in vars(ticks).values())
    result = audit.finish()
    assert (result.first_step, result.last_step) == (0, 2999)
    assert result.lost_by_message["HIL_Tick"] == 5
    assert ticks.missing(0) == {1000, 1001, 1002, 1003, 2500}
    assert ticks.missing(1002) == {1002, 1003, 2500}
    # ticks that are not one run's (a selftest's indices): no steps
    other = LogAudit(protocol)
    for fid, data in _ticks(protocol, [5, 3, 9]):
        other.add(fid, data, None)
    assert other.finish().first_step is None


def test_a_step_tracker_holds_a_bounded_number_of_plant_frames(protocol) -> None:
    """On a bus whose ticks stopped, the plant's frames are not held for ever."""
    from hil.analysis.audit import StepSchedule

    tracker = StepTracker(StepSchedule(protocol))
    fid = protocol.spec("PLANT_Driveline").frame_id
    placed = [p for i in range(PENDING_LIMIT + 10) for p in tracker.feed(fid, bytes(8), i)]
    assert [p.item for p in placed] == list(range(10)), "the oldest, in order"
    assert len(tracker.flush()) == PENDING_LIMIT
