"""The precompiled codec is bit-identical to cantools (+ the autosar-e2e reference) on every
message: encode over many seeded random values (on the raw grid, between grid points, at
half steps, at and beyond the range edges), decode over random payloads and valid frames."""

from __future__ import annotations

import random

import cantools
import pytest
from e2e.p01 import e2e_p01_check, e2e_p01_protect

from hil.protocol import EncodeError, FrameError, Protocol, RejectReason, e2e
from hil.protocol.messages import as_signals

SEED = 20240611
E2E = ("CRC", "AliveCounter")
SECOC = ("Freshness", "Mac", "Epoch")  # set by the protocol (SecOC), zero in the codec's frame


def _signals(protocol: Protocol, name: str):
    return [
        s for s in protocol.database.get_message_by_name(name).signals if s.name not in E2E + SECOC
    ]


def _random_value(rng: random.Random, sig) -> float | int:
    """A value of every kind the encoder meets: on the grid, off it, at half steps, at the edges
    (within and beyond cantools' tolerance), outside the range."""
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    raw = rng.randint(lo, hi)
    kind = rng.random()
    if sig.scale == 1 and sig.offset == 0 and kind < 0.5:
        return raw  # integers as the firmware sends them
    if kind < 0.35:
        return raw * sig.scale + sig.offset
    if kind < 0.55:
        return (raw + rng.uniform(-0.5, 0.5)) * sig.scale + sig.offset
    if kind < 0.7:
        return (raw + 0.5) * sig.scale + sig.offset  # rounding ties
    edge = rng.choice([sig.minimum, sig.maximum])
    if kind < 0.85:
        return edge + rng.choice([-1, 1]) * abs(sig.scale) * rng.choice([0.0, 0.5e-6, 0.99e-6])
    return edge + rng.choice([-1, 1]) * abs(sig.scale) * rng.choice([2e-6, 0.5, 1.0, 3.0])


def _cantools_frame(message, values: dict, data_id: int | None, counter: int) -> bytes:
    full = dict(values)
    full.update({s.name: 0 for s in message.signals if s.name in SECOC})
    if data_id is not None:
        full.update(CRC=0, AliveCounter=counter)
    data = bytearray(message.encode(full, strict=True, padding=False))
    if data_id is not None:
        e2e_p01_protect(data, data_id, increment_counter=False)
    return bytes(data)


@pytest.mark.parametrize("name", sorted(Protocol().specs))
def test_encode_is_bit_identical_to_cantools(protocol: Protocol, name: str) -> None:
    rng = random.Random(f"{SEED}-{name}")
    spec = protocol.spec(name)
    codec = protocol.codec(name)
    message = protocol.database.get_message_by_name(name)
    signals = _signals(protocol, name)
    accepted = refused = 0
    for k in range(1500):
        values = {s.name: _random_value(rng, s) for s in signals}
        counter = k % 15
        try:
            expected = _cantools_frame(message, values, spec.e2e_data_id, counter)
        except cantools.database.EncodeError:
            with pytest.raises(EncodeError):
                codec.encode(codec.values_of(values), counter)
            refused += 1
            continue
        got = protocol.encode(name, values, counter)
        assert got == expected, f"{name} {values}: {got.hex()} != {expected.hex()}"
        typed = protocol.from_signals(name, values)
        assert protocol.encode_message(typed, counter) == expected
        accepted += 1
    assert accepted > 300 and refused > 30, (accepted, refused)


@pytest.mark.parametrize("name", sorted(Protocol().specs))
def test_saturated_encode_is_cantools_of_the_clipped_values(protocol: Protocol, name: str) -> None:
    """The saturating encoder (sensors, logs) over the same random values: the frame cantools
    encodes of the values clipped to their ranges, typed or not (the generated fast path for
    values in the range, the generic one for the others)."""
    rng = random.Random(f"{SEED}-saturate-{name}")
    spec = protocol.spec(name)
    codec = protocol.codec(name)
    message = protocol.database.get_message_by_name(name)
    signals = _signals(protocol, name)
    clipped_some = 0
    for k in range(600):
        values = {s.name: _random_value(rng, s) for s in signals}
        clipped = protocol.saturate(name, values)
        clipped_some += clipped != values
        expected = _cantools_frame(message, clipped, spec.e2e_data_id, k % 15)
        got = bytes(codec.encode(codec.values_of(values), k % 15, saturate=True))
        assert got == expected, f"{name} {values}: {got.hex()} != {expected.hex()}"
        typed = protocol.from_signals(name, values)
        assert protocol.encode_message(typed, k % 15, saturate=True) == expected
    assert clipped_some > 30, clipped_some


@pytest.mark.parametrize("name", sorted(Protocol().specs))
def test_decode_is_bit_identical_to_cantools(protocol: Protocol, name: str) -> None:
    rng = random.Random(f"{SEED}-decode-{name}")
    spec = protocol.spec(name)
    message = protocol.database.get_message_by_name(name)
    signals = _signals(protocol, name)
    ok = bad = 0
    for k in range(1500):
        if k % 2:  # a random payload, CRC made valid (most are out of some range)
            data = bytearray(rng.randbytes(spec.length))
            if spec.e2e_data_id is not None:
                data[1] = (data[1] & 0xF0) | rng.randrange(15)
                e2e_p01_protect(data, spec.e2e_data_id, increment_counter=False)
        else:  # a valid frame of random values
            values = {}
            for s in signals:
                lo = round((s.minimum - s.offset) / s.scale)
                hi = round((s.maximum - s.offset) / s.scale)
                values[s.name] = rng.randint(lo, hi) * s.scale + s.offset
            data = bytearray(_cantools_frame(message, values, spec.e2e_data_id, k % 15))
        reference = message.decode(bytes(data), decode_choices=False, scaling=True)
        outside = [
            s.name
            for s in signals
            if not (
                s.minimum - abs(s.scale) / 2 <= reference[s.name] <= s.maximum + abs(s.scale) / 2
            )
        ]
        if outside:
            with pytest.raises(FrameError) as err:
                protocol.decode(spec.frame_id, bytes(data))
            assert err.value.reason is RejectReason.RANGE and outside[0] in str(err.value)
            bad += 1
            continue
        decoded = protocol.decode(spec.frame_id, bytes(data))
        expected = {s.name: reference[s.name] for s in signals}
        got = as_signals(decoded.message)
        assert got == expected, f"{name} {data.hex()}"
        assert all(type(got[key]) is type(expected[key]) for key in expected), (got, expected)
        if spec.e2e_data_id is not None:
            assert decoded.counter == reference["AliveCounter"]
        ok += 1
    assert ok >= 750, (ok, bad)


@pytest.mark.parametrize(
    "name", sorted(n for n, s in Protocol().specs.items() if s.e2e_data_id is not None)
)
def test_crc_check_agrees_with_the_e2e_reference(protocol: Protocol, name: str) -> None:
    rng = random.Random(f"{SEED}-crc-{name}")
    spec = protocol.spec(name)
    good = bytearray(
        protocol.encode(name, protocol.decode(spec.frame_id, _valid(protocol, name)).signals)
    )
    for _ in range(300):
        data = bytearray(good)
        for _ in range(rng.randint(1, 3)):
            bit = rng.randrange(8 * spec.length)
            data[bit // 8] ^= 1 << (bit % 8)
        if e2e_p01_check(bytearray(data), spec.e2e_data_id):
            continue  # a multi-bit error the CRC cannot see: then other checks apply
        with pytest.raises(FrameError) as err:
            protocol.decode(spec.frame_id, bytes(data))
        assert err.value.reason is RejectReason.CRC


def _valid(protocol: Protocol, name: str) -> bytes:
    values = {s.name: s.minimum for s in _signals(protocol, name)}
    return protocol.encode(name, values, 4)


def test_protect_is_the_e2e_reference() -> None:
    """`e2e.protect` (the package's CRC-8 called positionally) writes the CRC byte that
    ``e2e_p01_protect`` (mode BOTH, counter kept) writes, over random frames and data ids."""
    rng = random.Random(f"{SEED}-protect")
    for _ in range(5000):
        data = bytearray(rng.randbytes(rng.randint(2, 8)))
        data[1] = (data[1] & 0xF0) | rng.randrange(15)
        data_id = rng.randrange(1 << 16)
        expected = bytearray(data)
        e2e_p01_protect(expected, data_id, increment_counter=False)
        e2e.protect(data, data_id)
        assert data == expected, (data_id, data.hex(), expected.hex())


def test_counter_15_and_short_frames_are_rejected(protocol: Protocol) -> None:
    """Counter 15 is invalid in profile 1: the E2E check refuses it even with its CRC."""
    spec = protocol.spec("TCU_ClutchCmd")
    data = bytearray(_valid(protocol, "TCU_ClutchCmd"))
    data[1] |= 0x0F
    e2e_p01_protect(data, spec.e2e_data_id, increment_counter=False)
    with pytest.raises(FrameError, match="alive counter 15") as err:
        protocol.decode(spec.frame_id, bytes(data))
    assert err.value.reason is RejectReason.CRC
    with pytest.raises(FrameError) as err:
        protocol.decode(spec.frame_id, bytes(data[:7]))
    assert err.value.reason is RejectReason.LENGTH


def test_saturation_limits_to_the_dbc_range(protocol: Protocol) -> None:
    """`saturate` gives the frame of the values clipped to their ranges, infinities included."""
    name = "PLANT_Driveline"
    wild = {"ClutchSpeed": 1e9, "WheelSpeed": -float("inf"), "ThrowoutPosMeas": 3.0}
    typed = protocol.from_signals(name, wild)
    expected = protocol.encode(name, protocol.saturate(name, wild), 2)
    assert protocol.encode_message(typed, 2, saturate=True) == expected
    assert protocol.decode(protocol.spec(name).frame_id, expected).signals == {
        "ClutchSpeed": 600.0,
        "WheelSpeed": -10.0,
        "ThrowoutPosMeas": 3.0,
    }
    with pytest.raises(EncodeError, match="ClutchSpeed"):
        protocol.encode_message(typed, 2)
    with pytest.raises(EncodeError, match="not a finite"):
        protocol.encode_message(
            protocol.from_signals(name, {**wild, "ClutchSpeed": float("nan")}), 2, saturate=True
        )


def test_the_command_frames_keep_their_mac_bytes_free(protocol: Protocol) -> None:
    for name in ("TCU_ClutchCmd", "TCU_EngineTorqueReq"):
        values = {s.name: s.maximum for s in _signals(protocol, name)}
        assert protocol.encode(name, values, 14)[4:] == bytes(4), name
