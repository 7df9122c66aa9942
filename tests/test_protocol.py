"""The DBC and hil.protocol: ranges, strict encoding, E2E profile 1 checks."""

from __future__ import annotations

import can
import pytest
from e2e.p01 import e2e_p01_protect

from hil.protocol import (
    EncodeError,
    FrameError,
    Protocol,
    Receiver,
    RejectReason,
    Sender,
)
from hil.protocol.join import JOIN_MESSAGES


def _raw_limits(sig):
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    return lo, hi


def _base_values(protocol: Protocol, name: str) -> dict[str, float]:
    message = protocol.database.get_message_by_name(name)
    return {
        s.name: s.minimum
        for s in message.signals
        if s.name not in ("CRC", "AliveCounter", "Freshness", "Mac", "Epoch")
    }


def test_dbc_nodes_senders_cycle_times(protocol: Protocol) -> None:
    assert sorted(n.name for n in protocol.database.nodes) == ["ECU", "LOGGER", "PLANT", "TCU"]
    for spec in protocol.specs.values():
        assert spec.senders, f"{spec.name} has no sender"
        if spec.name in JOIN_MESSAGES:  # event frames of the SecOC join: no cycle
            assert spec.cycle_time_s is None, spec.name
            continue
        assert spec.cycle_time_s is not None and spec.cycle_time_s > 0, (
            f"{spec.name}: no GenMsgCycleTime"
        )
        message = protocol.database.get_message_by_name(spec.name)
        assert message.comment, f"{spec.name} has no comment"
        for sig in message.signals:
            assert sig.minimum is not None and sig.maximum is not None, (
                f"{spec.name}.{sig.name}: no range"
            )
    # The safety-relevant frames are E2E protected, the command frames keep 4 bytes for a MAC.
    protected = {s.name for s in protocol.specs.values() if s.e2e_data_id is not None}
    assert protected >= {
        "ECU_EngineStatus",
        "TCU_ClutchCmd",
        "TCU_EngineTorqueReq",
        "PLANT_Driveline",
        "PLANT_Vehicle",
        "PLANT_Crank",
        "DRIVER_Input",
    }
    for name in ("TCU_ClutchCmd", "TCU_EngineTorqueReq"):  # bytes 4..7: freshness and MAC
        message = protocol.database.get_message_by_name(name)
        layout = {s.name: (s.start, s.length, s.byte_order) for s in message.signals}
        assert layout["Freshness"] == (32, 8, "little_endian"), name
        assert layout["Mac"] == (47, 24, "big_endian"), name  # bytes 5..7, MSB first (1.9)
        used = max(
            s.start + s.length for s in message.signals if s.name not in ("Freshness", "Mac")
        )
        assert used <= 32, f"{name} uses bits up to {used}; bytes 4..7 are SecOC's"
    # HIL_Truth has no receiver: no firmware may read it.
    assert protocol.specs["HIL_Truth"].receivers == ()


@pytest.mark.parametrize(
    ("message", "signal", "low", "high", "resolution"),
    [
        ("ECU_EngineStatus", "EngineTorqueActual", -73, 320, 0.1),
        ("TCU_EngineTorqueReq", "TorqueRequest", -73, 320, 0.1),
        ("TCU_ControlStatus", "ClutchTorqueSetpoint", 0, 425, 0.1),
        ("HIL_Truth", "TrueClutchTorque", -425, 425, 0.1),
        ("ECU_EngineStatus", "EngineSpeed", 0, 600, 0.01),
        ("PLANT_Crank", "CrankSpeed", 0, 600, 0.01),
        ("PLANT_Driveline", "ClutchSpeed", 0, 600, 0.01),
        ("TCU_ClutchCmd", "ThrowoutPosCmd", 0, 10, 0.001),
        ("PLANT_Driveline", "ThrowoutPosMeas", 0, 10, 0.001),
    ],
)
def test_ranges_cover_the_physics(protocol, message, signal, low, high, resolution) -> None:
    sig = protocol.database.get_message_by_name(message).get_signal_by_name(signal)
    assert sig.minimum <= low and sig.maximum >= high, (
        f"{message}.{signal} [{sig.minimum}, {sig.maximum}]"
    )
    assert sig.scale <= resolution + 1e-12
    if signal in ("EngineTorqueActual", "TorqueRequest"):
        assert sig.minimum < -73 and sig.maximum > 320, (
            "engine torque needs headroom beyond -73..320"
        )


def test_round_trip_at_every_signal_edge(protocol: Protocol) -> None:
    checked = 0
    for name, spec in protocol.specs.items():
        message = protocol.database.get_message_by_name(name)
        for sig in message.signals:
            if sig.name in ("CRC", "AliveCounter", "Freshness", "Mac", "Epoch"):
                continue
            lo, hi = _raw_limits(sig)
            for raw in (lo, lo + 1, (lo + hi) // 2, hi - 1, hi):
                values = _base_values(protocol, name)
                values[sig.name] = raw * sig.scale + sig.offset
                counter = checked % 15
                data = protocol.encode(name, values, counter)
                decoded = protocol.decode(spec.frame_id, data)
                for key, expected in values.items():
                    assert decoded.signals[key] == pytest.approx(
                        expected, abs=sig.scale / 2 + 1e-9
                    ), f"{name}.{key}: sent {expected}, got {decoded.signals[key]}"
                if spec.e2e_data_id is not None:
                    assert decoded.counter == counter
                    assert "AliveCounter" not in decoded.signals and "CRC" not in decoded.signals
                checked += 1
    assert checked > 200


def test_strict_encoding_refuses_out_of_range(protocol: Protocol) -> None:
    for name in protocol.specs:
        message = protocol.database.get_message_by_name(name)
        for sig in message.signals:
            if sig.name in ("CRC", "AliveCounter", "Freshness", "Mac", "Epoch"):
                continue
            for bad in (sig.minimum - sig.scale, sig.maximum + sig.scale):
                values = _base_values(protocol, name)
                values[sig.name] = bad
                with pytest.raises(EncodeError, match=sig.name):
                    protocol.encode(name, values)


def test_encoding_errors_name_the_problem(protocol: Protocol) -> None:
    values = _base_values(protocol, "TCU_ClutchCmd")
    with pytest.raises(EncodeError, match="unknown message"):
        protocol.encode("NoSuchMessage", values)
    with pytest.raises(EncodeError, match="Bogus"):
        protocol.encode("TCU_ClutchCmd", {**values, "Bogus": 1.0})
    with pytest.raises(EncodeError, match="ThrowoutPosCmd.*not a finite"):
        protocol.encode("TCU_ClutchCmd", {**values, "ThrowoutPosCmd": float("nan")})
    missing = dict(values)
    del missing["ThrowoutPosCmd"]
    with pytest.raises(EncodeError, match="ThrowoutPosCmd"):
        protocol.encode("TCU_ClutchCmd", missing)
    with pytest.raises(EncodeError, match="alive counter"):
        protocol.encode("TCU_ClutchCmd", values, counter=15)


def _frames(protocol: Protocol, name: str, n: int) -> list[can.Message]:
    sender = Sender(protocol)
    out = []
    for k in range(n):
        values = _base_values(protocol, name)
        values["ThrowoutPosCmd"] = 0.001 * k
        out.append(sender.message(name, values))
    return out


def test_alive_counter_wraps_at_14(protocol: Protocol) -> None:
    counters = [
        protocol.decode(f.arbitration_id, f.data).counter
        for f in _frames(protocol, "TCU_ClutchCmd", 32)
    ]
    assert counters[:16] == [*range(15), 0]
    receiver = Receiver(protocol, ["TCU_ClutchCmd"])
    for frame in _frames(protocol, "TCU_ClutchCmd", 32):
        assert receiver.accept(frame) is not None
    assert receiver.stats.accepted == 32 and receiver.stats.lost == 0


def test_every_single_bit_error_is_caught_and_changes_nothing(protocol: Protocol) -> None:
    frames = _frames(protocol, "TCU_ClutchCmd", 3)
    receiver = Receiver(protocol, ["TCU_ClutchCmd"])
    assert receiver.accept(frames[0]) is not None
    for bit in range(64):
        data = bytearray(frames[1].data)
        data[bit // 8] ^= 1 << (bit % 8)
        bad = can.Message(arbitration_id=frames[1].arbitration_id, data=data, is_extended_id=False)
        assert receiver.accept(bad) is None, f"bit {bit} flipped was accepted"
        assert receiver.last_error.reason in (RejectReason.CRC, RejectReason.RANGE)
    # The counter state is untouched: the genuine next frame is in sequence, nothing lost.
    assert receiver.accept(frames[1]) is not None
    assert receiver.accept(frames[2]) is not None
    assert receiver.stats.lost == 0
    assert receiver.stats.rejected[RejectReason.CRC] >= 60


def test_replayed_and_repeated_frames_are_rejected(protocol: Protocol) -> None:
    frames = _frames(protocol, "TCU_ClutchCmd", 10)
    receiver = Receiver(protocol, ["TCU_ClutchCmd"])
    for f in frames[:8]:
        assert receiver.accept(f) is not None
    # The same frame again: repeated counter.
    assert receiver.accept(frames[7]) is None
    assert receiver.last_error.reason is RejectReason.COUNTER_REPEATED
    # A frame recorded earlier and replayed: out of sequence.
    assert receiver.accept(frames[2]) is None
    assert receiver.last_error.reason is RejectReason.COUNTER_SEQUENCE
    # The genuine stream goes on undisturbed.
    assert receiver.accept(frames[8]) is not None
    assert receiver.accept(frames[9]) is not None
    assert receiver.stats.rejected_total == 2 and receiver.stats.lost == 0


def test_lost_frames_are_counted_and_a_restarted_sender_resynchronises(protocol: Protocol) -> None:
    frames = _frames(protocol, "TCU_ClutchCmd", 12)
    receiver = Receiver(protocol, ["TCU_ClutchCmd"], max_delta_counter=3)
    for f in (frames[0], frames[1], frames[3]):  # frame 2 lost on the bus
        assert receiver.accept(f) is not None
    assert receiver.stats.lost == 1
    restarted = _frames(protocol, "TCU_ClutchCmd", 4)  # a new sender starts again at counter 0
    assert receiver.accept(restarted[0]) is None  # counter 0 after 3: out of sequence
    assert receiver.accept(restarted[1]) is None  # a node never resynchronises in-stream
    receiver.resync("TCU_ClutchCmd")  # what the node does when the message has timed out
    assert receiver.accept(restarted[2]) is not None
    assert receiver.accept(restarted[3]) is not None


def test_a_frozen_counter_stays_rejected_after_the_timeout_resync(protocol: Protocol) -> None:
    """A sender whose alive counter froze repeats it: the node's timeout resync must not take
    the frozen counter once per timeout; a counter that moves on (or a restart) is taken."""
    frames = _frames(protocol, "TCU_ClutchCmd", 6)
    receiver = Receiver(protocol, ["TCU_ClutchCmd"])
    for f in frames[:4]:
        assert receiver.accept(f) is not None
    for _ in range(3):  # the counter froze at frame 3's: every resync sees it again
        assert receiver.accept(frames[3]) is None
        receiver.resync("TCU_ClutchCmd", confirm=True)
        assert receiver.accept(frames[3]) is None
        assert receiver.last_error.reason is RejectReason.COUNTER_REPEATED
    assert receiver.accept(frames[5]) is not None  # the counter moves again (frame 4 lost)
    restarted = _frames(protocol, "TCU_ClutchCmd", 2)  # counter 0 again, after a timeout
    receiver.resync("TCU_ClutchCmd", confirm=True)
    assert receiver.accept(restarted[0]) is not None


def test_a_replay_of_consecutive_old_frames_never_gets_through(protocol: Protocol) -> None:
    frames = _frames(protocol, "TCU_ClutchCmd", 12)
    receiver = Receiver(protocol, ["TCU_ClutchCmd"])
    for f in frames[:9]:
        assert receiver.accept(f) is not None
    for old in frames[2:7]:  # five consecutive recorded frames replayed
        assert receiver.accept(old) is None
    assert receiver.accept(frames[9]) is not None, "the genuine stream must go on"
    assert receiver.stats.rejected[RejectReason.COUNTER_SEQUENCE] == 5


def test_log_analysis_resynchronises_in_stream(protocol: Protocol) -> None:
    frames = _frames(protocol, "TCU_ClutchCmd", 6)
    receiver = Receiver(protocol, ["TCU_ClutchCmd"], resync_frames=2)
    for f in frames[:4]:
        assert receiver.accept(f) is not None
    restarted = _frames(protocol, "TCU_ClutchCmd", 3)
    assert receiver.accept(restarted[0]) is None
    assert receiver.accept(restarted[1]) is not None  # second consecutive frame: restarted sender
    assert receiver.accept(restarted[2]) is not None


def test_length_unknown_id_and_range_errors(protocol: Protocol) -> None:
    receiver = Receiver(protocol, ["TCU_ClutchCmd", "DRIVER_Input"])
    good = _frames(protocol, "TCU_ClutchCmd", 1)[0]
    short = can.Message(
        arbitration_id=good.arbitration_id, data=good.data[:6], is_extended_id=False
    )
    assert receiver.accept(short) is None and receiver.last_error.reason is RejectReason.LENGTH
    unknown = can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False)
    assert (
        receiver.accept(unknown) is None and receiver.last_error.reason is RejectReason.UNKNOWN_ID
    )
    extended = can.Message(
        arbitration_id=good.arbitration_id, data=bytes(good.data), is_extended_id=True
    )
    assert (
        receiver.accept(extended) is None and receiver.last_error.reason is RejectReason.NOT_CLASSIC
    )
    # AccelPedal 102.3 % (raw 1023, what its 10 bits hold) with a valid CRC: out of range.
    driver = protocol.spec("DRIVER_Input")
    data = bytearray(
        protocol.database.get_message_by_name("DRIVER_Input").encode(
            {"CRC": 0, "AliveCounter": 0, "LaunchRequest": 0, "AccelPedal": 102.3, "BrakePedal": 0},
            strict=False,
        )
    )
    e2e_p01_protect(data, driver.e2e_data_id, increment_counter=False)
    frame = can.Message(arbitration_id=driver.frame_id, data=data, is_extended_id=False)
    assert receiver.accept(frame) is None
    assert receiver.last_error.reason is RejectReason.RANGE and "AccelPedal" in str(
        receiver.last_error
    )
    # A valid frame of a message this node does not watch is ignored, not rejected.
    other = Sender(protocol).message("PLANT_Crank", {"CrankSpeed": 80.0})
    assert receiver.accept(other) is None and receiver.stats.ignored == 1
    assert receiver.stats.rejected_total == 4
    with pytest.raises(FrameError, match="CRC"):
        bad = bytearray(good.data)
        bad[0] ^= 0xFF
        Receiver(protocol, ["TCU_ClutchCmd"]).check(
            can.Message(arbitration_id=good.arbitration_id, data=bad, is_extended_id=False)
        )


def test_a_shared_decode_memo_gives_every_receiver_its_own_checks() -> None:
    """`Protocol.frame_memo` (hil sim): one decode per frame object, but each receiver keeps its
    own alive-counter state, and a different frame object (a hook's altered copy) is decoded
    by itself, so a spoiled copy of a frame already decoded is still rejected."""
    shared = Protocol()
    shared.frame_memo = {}
    frames = _frames(shared, "TCU_ClutchCmd", 3)
    a, b = Receiver(shared, ["TCU_ClutchCmd"]), Receiver(shared, ["TCU_ClutchCmd"])
    first = [a.accept(frames[0]), b.accept(frames[0])]
    assert first[0] == first[1] and first[0] is not None
    assert len(shared.frame_memo) == 1
    assert a.accept(frames[0]) is None  # a's counter state: the same frame again
    assert a.last_error.reason is RejectReason.COUNTER_REPEATED
    bad = bytearray(frames[1].data)
    bad[3] ^= 0x10
    spoiled = can.Message(arbitration_id=frames[1].arbitration_id, data=bad, is_extended_id=False)
    assert a.accept(frames[1]) is not None  # decoded and remembered
    assert b.accept(spoiled) is None and b.last_error.reason is RejectReason.CRC
    assert b.accept(frames[1]) is not None and b.stats.lost == 0
    for _ in range(300):  # bounded: it starts again instead of growing
        a.accept(_frames(shared, "TCU_ClutchCmd", 1)[0])
    assert len(shared.frame_memo) <= 256
