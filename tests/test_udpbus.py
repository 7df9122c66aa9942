"""hil.transport.udp.HostUdpBus: python-can's udp_multicast bus with a leaner receive path."""

from __future__ import annotations

import time

import can
import pytest

from hil.transport.spec import open_bus
from hil.transport.udp import HostUdpBus


def plain_bus(spec) -> can.BusABC:
    """python-can's own udp_multicast bus on the same group and port."""
    return can.Bus(
        interface="udp_multicast", channel=spec.channel, port=spec.options["port"], hop_limit=0
    )


FRAMES = [
    can.Message(
        arbitration_id=0x080, data=b"\x01\x00\x00\x00\x00\x00\x00\x00", is_extended_id=False
    ),
    can.Message(arbitration_id=0x7F0, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF, data=b"\xff" * 8, is_extended_id=True),
    can.Message(arbitration_id=0x123, data=bytes(range(12)), is_fd=True, bitrate_switch=True),
]


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_fd == b.is_fd
        and a.bitrate_switch == b.bitrate_switch
        and bytes(a.data) == bytes(b.data)
        and a.dlc == b.dlc
    )


def test_open_bus_gives_the_lean_bus_for_udp_multicast(udp_spec) -> None:
    bus = open_bus(udp_spec)
    try:
        assert isinstance(bus, HostUdpBus)
    finally:
        bus.shutdown()


def test_interoperates_with_python_cans_own_bus_both_ways(udp_spec) -> None:
    lean, plain = open_bus(udp_spec), plain_bus(udp_spec)
    try:
        for sender, receiver in ((plain, lean), (lean, plain)):
            before = time.time()
            for msg in FRAMES:
                sender.send(msg)
            got = [receiver.recv(2.0) for _ in FRAMES]
            assert all(m is not None for m in got)
            assert all(same_frame(a, b) for a, b in zip(FRAMES, got, strict=True))
            assert all(before - 1.0 <= m.timestamp <= time.time() + 1.0 for m in got)
            while sender.recv(0.05) is not None:  # the sender hears itself (multicast loop)
                pass
    finally:
        lean.shutdown()
        plain.shutdown()


def test_recv_waits_for_a_frame_and_times_out_without_one(udp_spec) -> None:
    rx = open_bus(udp_spec)
    try:
        t0 = time.monotonic()
        assert rx.recv(0.1) is None
        assert 0.08 <= time.monotonic() - t0 < 5.0
        assert rx.recv(0.0) is None
    finally:
        rx.shutdown()


def test_a_burst_arrives_whole_and_in_order(udp_spec) -> None:
    tx, rx = plain_bus(udp_spec), open_bus(udp_spec)
    try:
        for i in range(500):
            tx.send(
                can.Message(arbitration_id=i, data=i.to_bytes(2, "little"), is_extended_id=False)
            )
        ids = []
        while (msg := rx.recv(0.2)) is not None:
            ids.append(msg.arbitration_id)
        assert ids == list(range(500))
    finally:
        tx.shutdown()
        rx.shutdown()


def test_filters_and_classic_only_behave_as_python_can(udp_spec) -> None:
    tx = plain_bus(udp_spec)
    filtered = open_bus(udp_spec)
    filtered.set_filters([{"can_id": 0x7F0, "can_mask": 0x7FF, "extended": False}])
    classic = HostUdpBus(
        channel=udp_spec.channel, port=udp_spec.options["port"], hop_limit=0, fd=False
    )
    try:
        for msg in FRAMES:
            tx.send(msg)
        assert filtered.recv(2.0).arbitration_id == 0x7F0
        got = []
        while (msg := classic.recv(0.2)) is not None:
            got.append(msg.arbitration_id)
        assert got == [0x080, 0x7F0, 0x1ABCDEF]  # the FD frame is skipped without FD
    finally:
        for bus in (tx, filtered, classic):
            bus.shutdown()


def test_a_closed_bus_cannot_receive(udp_spec) -> None:
    rx = open_bus(udp_spec)
    rx.shutdown()
    with pytest.raises((can.CanOperationError, OSError)):
        rx.recv(0.0)
