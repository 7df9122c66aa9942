"""The CAN wire model (`hil.transport.can_wire`) against closed forms: a frame's bits with
stuffing within [the unstuffed count, the worst case], an all-zero frame counted by hand, the
arbitration by id, the bus load of the rig's own traffic against the docs' worst-case figure,
and what a flood of a low id does to the rig's frames."""

from __future__ import annotations

import random

import pytest

from hil.analysis.decode import iter_frames
from hil.run.sim import simulate
from hil.scenario.load import load_scenario
from hil.transport.can_wire import ERROR_FRAME_BITS, Offer, Wire, crc15, frame_bits, worst_case_bits

RUN_S = 1.0


def test_the_bits_of_a_frame_lie_between_the_unstuffed_count_and_the_worst_case() -> None:
    rng = random.Random(1)
    for _ in range(5000):
        n, extended = rng.randint(0, 8), rng.random() < 0.3
        frame_id = rng.randrange(1 << (29 if extended else 11))
        data = bytes(rng.randrange(256) for _ in range(n))
        bits = frame_bits(frame_id, data, extended=extended)
        low = (67 if extended else 47) + 8 * n
        assert low <= bits <= worst_case_bits(n, extended=extended), (frame_id, data, bits)


def test_an_all_zero_frame_by_hand() -> None:
    # SOF, id, RTR, IDE, r0, DLC: 19 zeros; CRC-15 of zeros is 0: 15 more; a stuff bit after
    # every 5 equal bits: 6; then the 13 bits of the tail and the intermission
    assert crc15([0] * 19) == 0
    assert frame_bits(0x000, b"") == 34 + 6 + 13
    assert worst_case_bits(8) == 47 + 64 + (34 + 64 - 1) // 4 == 135


def test_the_lowest_id_waiting_wins_and_a_frame_on_the_wire_finishes() -> None:
    wire = Wire(500_000)
    out = wire.send([Offer(0.0, 0x300, b"\x01"), Offer(0.0, 0x100, b"\x01"), Offer(1e-5, 0x050)])
    # 0x300 and 0x100 wait together: 0x100 first; 0x050 comes while 0x100 is on the wire
    assert [o.frame_id for _, o in out] == [0x100, 0x050, 0x300]
    first = frame_bits(0x100, b"\x01") / 500_000
    assert out[0][0] == pytest.approx(first)


def test_a_sender_s_frames_keep_their_order_and_the_queues_heads_arbitrate() -> None:
    wire = Wire(500_000)
    out = wire.send(
        [
            Offer(0.0, 0x300, b"\x01", sender="a"),
            Offer(0.0, 0x080, b"\x01", sender="a"),  # behind a's 0x300: it cannot overtake it
            Offer(0.0, 0x200, b"\x01", sender="b"),
        ]
    )
    assert [o.frame_id for _, o in out] == [0x200, 0x300, 0x080]
    ends = [t for t, _ in out]
    assert ends[-1] == pytest.approx(
        sum(frame_bits(i, b"\x01") for i in (0x200, 0x300, 0x080)) / 500_000
    )


def test_a_full_transmit_queue_loses_the_frame_and_an_error_frame_goes_first() -> None:
    wire = Wire(500_000, tx_queue_frames=2)
    lost = []
    wire.on_lost = lost.append
    offers = [Offer(0.0, 0x100 + i, bytes(8), f"m{i}", sender="a") for i in range(3)]
    out = wire.send([*offers, Offer(0.0, 0, b"", "error", sender="x", error=True)])
    assert [o.name for _, o in out] == ["error", "m0", "m1"]
    assert [o.name for o in lost] == ["m2"] and wire.stats.lost == {"m2": 1}
    assert out[0][0] == pytest.approx(ERROR_FRAME_BITS / 500_000)


def test_step_by_step_is_the_same_as_all_at_once() -> None:
    offers = [
        Offer(k * 1e-4, 0x100 + (k * 37) % 300, bytes(k % 9), sender=f"s{k % 3}") for k in range(60)
    ]
    whole = Wire(500_000).send(offers)
    stepped, wire, i = [], Wire(500_000), 0
    for horizon in (0.0021, 0.0042, 0.0063, float("inf")):  # every offer before it is in
        while i < len(offers) and offers[i].t_s < horizon:
            wire.offer(offers[i])
            i += 1
        stepped += wire.advance(horizon)
    assert [(round(t, 9), o) for t, o in stepped] == [(round(t, 9), o) for t, o in whole]


@pytest.fixture(scope="module")
def rig_offers(tmp_path_factory) -> list[Offer]:
    """The nodes' frames of a run (not the recorder's acknowledgements: the docs' figure)."""
    folder = tmp_path_factory.mktemp("wire")
    simulate(load_scenario("launch_flat", [f"run.duration_s={RUN_S}"]), folder, seed=1)
    acks = {0x7F1, 0x7F4}  # HIL_LogAck, HIL_LogAckAuth
    return [
        Offer(m.timestamp, m.arbitration_id, bytes(m.data), f"0x{m.arbitration_id:03X}")
        for _, m in iter_frames(folder / "bus.log")
        if m.arbitration_id not in acks
    ]


def test_the_rig_s_bus_load_is_the_docs_worst_case_figure(rig_offers) -> None:
    """docs/measurements.md: 47.8 % with worst-case stuffing (closed form, from the DBC)."""
    worst = Wire(500_000, worst_case=True)
    worst.send(rig_offers, span_s=RUN_S)
    assert worst.stats.load == pytest.approx(0.478, abs=0.01)
    exact = Wire(500_000)
    exact.send(rig_offers, span_s=RUN_S)
    assert 0.393 < exact.stats.load < worst.stats.load  # between nominal and worst case


def test_a_flood_of_a_low_id_delays_then_starves_the_rig_s_frames(rig_offers) -> None:
    def p99(rate_hz: float) -> float:
        flood = [Offer(k / rate_hz, 0x050, bytes(8), "flood") for k in range(int(RUN_S * rate_hz))]
        wire = Wire(500_000)
        wire.send(rig_offers + flood, span_s=RUN_S)
        return wire.stats.latency_summary()["0x100"]["p99_ms"]  # TCU_ClutchCmd

    quiet, flooded, saturated = p99(1e-9), p99(1000.0), p99(4000.0)
    assert flooded - quiet >= 0.2, (quiet, flooded)  # delayed
    assert saturated > 10.0, saturated  # later than a step: starved
