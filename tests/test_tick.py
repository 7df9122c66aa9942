"""HIL_Tick protected: E2E profile 1, a run id per run, only the plant ends a run."""

from __future__ import annotations

import time

import can
import pytest
from e2e.p01 import e2e_p01_protect

from hil.node.adapters import build_adapter
from hil.node.foreign import ForeignRigError
from hil.node.runtime import TICK_RESYNC_S, Node
from hil.protocol import Protocol, RejectReason, Sender
from hil.protocol.messages import HilTick
from hil.protocol.values import RunState
from hil.run.processes import RunError
from hil.run.sim import simulate
from hil.run.supervise import supervise
from hil.scenario.load import load_scenario
from hil.transport.local import LocalChannel


@pytest.fixture
def follower(protocol):
    channel = LocalChannel()
    bus = channel.bus()
    node = Node(
        build_adapter("ecu", load_scenario("launch_flat")),
        bus,
        protocol,
        clock="lockstep",
        log=None,
    )
    yield node
    bus.shutdown()


def _ticks(protocol: Protocol, run_id: int, states: list[RunState]) -> list[can.Message]:
    sender = Sender(protocol)
    return [sender.message(HilTick(k, s, run_id)) for k, s in enumerate(states)]


def test_the_tick_is_e2e_protected_and_carries_the_run_id(protocol) -> None:
    spec = protocol.spec("HIL_Tick")
    assert spec.e2e_data_id == spec.frame_id == 0x080
    assert protocol.version == "clutch-hil 1.9"
    msg = Sender(protocol).message(HilTick(7, RunState.RUNNING, 0xBEEF))
    decoded = protocol.decode(msg.arbitration_id, bytes(msg.data))
    assert decoded.message == HilTick(7, RunState.RUNNING, 0xBEEF)


def test_a_forged_unprotected_end_of_run_is_rejected(follower, protocol) -> None:
    running = _ticks(protocol, 77, [RunState.RUNNING])[0]
    assert follower.handle(running) is not None and follower.run_id == 77  # from the first tick
    # the old, unprotected format: StepIndex in bytes 0..3, RunState=1 in byte 4
    forged = can.Message(
        arbitration_id=0x080, data=bytes([5, 0, 0, 0, 1, 0, 0, 0]), is_extended_id=False
    )
    for _ in range(3):
        assert follower.handle(forged) is None
    assert not follower.finished
    assert follower.receiver.stats.rejected[RejectReason.CRC] == 3


def test_a_tick_of_another_run_id_is_another_rig(follower, protocol) -> None:
    follower.run_id = 1000  # given on the command line
    (ours,) = _ticks(protocol, 1000, [RunState.RUNNING])
    (theirs,) = _ticks(protocol, 2000, [RunState.FINISHED])
    assert follower.handle(ours) is not None
    theirs.data[1] = (theirs.data[1] & 0xF0) | 1  # the next counter, CRC again: fully valid
    e2e_p01_protect(theirs.data, 0x080, increment_counter=False)
    with pytest.raises(ForeignRigError, match=r"run id 2000 .* run 1000: another rig"):
        follower.handle(theirs)
    assert not follower.finished


def test_only_a_valid_end_of_run_of_this_run_ends_a_follower(follower, protocol) -> None:
    frames = _ticks(protocol, 5, [RunState.RUNNING, RunState.RUNNING, RunState.FINISHED])
    for msg in frames[:2]:
        follower.handle(msg)
    assert not follower.finished
    follower.handle(frames[2])
    assert follower.finished


def test_after_lost_ticks_the_sequence_is_taken_up_again(follower, protocol) -> None:
    frames = _ticks(protocol, 9, [RunState.RUNNING] * 8)
    assert follower.handle(frames[0]) is not None
    # ticks 1..5 lost (counter jump 6 > 3): out of sequence while the ticks were recent ...
    assert follower.handle(frames[6]) is None
    assert follower.receiver.stats.rejected[RejectReason.COUNTER_SEQUENCE] == 1
    time.sleep(TICK_RESYNC_S * 2)  # ... but after a silence, a new sequence
    assert follower.handle(frames[7]) is not None
    assert follower._tick == 7
    assert follower.handle(frames[7]) is None  # and it is checked as before: repeated
    assert follower.receiver.stats.rejected == {  # the resynchronising tick is not counted
        RejectReason.COUNTER_SEQUENCE: 1,
        RejectReason.COUNTER_REPEATED: 1,
    }


def test_hil_sim_takes_its_run_id_from_the_seed_or_the_option(tmp_path) -> None:
    scenario = load_scenario("launch_flat", ["run.duration_s=0.1"])
    result = simulate(scenario, tmp_path / "a", seed=70000)
    assert {stats["run_id"] for stats in result.nodes.values()} == {70000 % 65536}
    result = simulate(scenario, tmp_path / "b", seed=1, run_id=321)
    assert {stats["run_id"] for stats in result.nodes.values()} == {321}


class _Child:
    """A stand-in for a node process: `poll` gives its exit code once `exits_at` has passed."""

    def __init__(self, exits_at: float | None, code: int = 0) -> None:
        self.exits_at = exits_at
        self.code = code

    def poll(self) -> int | None:
        if self.exits_at is not None and time.monotonic() >= self.exits_at:
            return self.code
        return None


class _Progress:
    step = 0
    broken = None


def test_a_follower_that_ends_before_the_plant_fails_the_run(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr("hil.run.supervise.FOLLOWER_GRACE_S", 0.2)
    now = time.monotonic()
    children = {"ecu": _Child(now + 0.05), "tcu": _Child(None), "plant": _Child(None)}
    (tmp_path / "ecu.txt").write_text("ECU: finished\n")
    with pytest.raises(RunError, match="node ECU ended before the plant ended the run"):
        supervise(children, _Progress(), 100, None, tmp_path)  # type: ignore[arg-type]


def test_followers_ending_just_before_the_plant_are_a_normal_end(tmp_path) -> None:
    now = time.monotonic()
    children = {"ecu": _Child(now + 0.05), "tcu": _Child(now + 0.05), "plant": _Child(now + 0.3)}
    supervise(children, _Progress(), 100, None, tmp_path)  # type: ignore[arg-type]
    assert all(c.poll() == 0 for c in children.values())


def test_a_realtime_follower_locks_its_release_to_the_plants_tick_plus_its_offset() -> None:
    """The ECU's task 2 ms, the TCU's 4 ms after the plant's tick: at most 1 ms per tick."""
    from firmware_sim.timebase import STEP_S
    from hil.node.adapters.ecu import EcuAdapter
    from hil.node.adapters.tcu import TcuAdapter
    from hil.node.runtime import PHASE_SLEW_S, Node

    assert EcuAdapter.phase_offset_s < TcuAdapter.phase_offset_s < STEP_S
    node = Node.__new__(Node)  # only the phase rule, no bus
    node.adapter = TcuAdapter.__new__(TcuAdapter)
    tick = 100.0
    on_time = tick + TcuAdapter.phase_offset_s
    assert node._phase_locked(on_time, tick) == pytest.approx(on_time)
    assert node._phase_locked(on_time + STEP_S, tick) == pytest.approx(on_time + STEP_S)
    late = on_time + 0.0003  # a small error is taken out at once
    assert node._phase_locked(late, tick) == pytest.approx(on_time)
    far = on_time + 0.004  # a large one at most PHASE_SLEW_S per tick, never a bunch of steps
    assert node._phase_locked(far, tick) == pytest.approx(far - PHASE_SLEW_S)
    early = on_time - 0.004
    assert node._phase_locked(early, tick) == pytest.approx(early + PHASE_SLEW_S)
