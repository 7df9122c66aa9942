"""hil.transport.udp_filter and HostUdpBus's kernel filters: no echo, ignored ids dropped, doorbells."""

from __future__ import annotations

import socket
import threading
import time

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from hil.transport.filters import id_filters
from hil.transport.spec import open_bus
from hil.transport.udp import DatagramError, HostUdpBus
from hil.transport.udp_filter import MAX_IDS, filter_program


def plain_bus(spec) -> can.BusABC:
    """python-can's own udp_multicast bus on the same group and port."""
    return can.Bus(
        interface="udp_multicast", channel=spec.channel, port=spec.options["port"], hop_limit=0
    )


def drain(bus: can.BusABC, timeout_s: float = 0.2) -> list[can.Message | str]:
    """Every frame `bus` receives until `timeout_s` passes without one ('bad' for a datagram
    that is no frame)."""
    got: list[can.Message | str] = []
    while True:
        try:
            msg = bus.recv(timeout_s)
        except DatagramError as exc:
            got.append(exc.kind)
            continue
        if msg is None:
            return got
        got.append(msg)


def frame(frame_id: int, **kwargs) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, **kwargs)


def test_a_bus_never_hears_itself_but_every_other_bus_does(udp_spec) -> None:
    a, b, plain = open_bus(udp_spec), open_bus(udp_spec), plain_bus(udp_spec)
    try:
        a.send(frame(0x100, data=b"\x01"))
        plain.send(frame(0x101, data=b"\x02"))
        assert [m.arbitration_id for m in drain(b)] == [0x100, 0x101]
        assert [m.arbitration_id for m in drain(a)] == [0x101]  # its own frame: no echo
        assert [m.arbitration_id for m in drain(plain) if m.arbitration_id == 0x100] == [0x100]
    finally:
        for bus in (a, b, plain):
            bus.shutdown()


def test_an_acceptance_filter_drops_only_well_formed_classic_data_frames_of_other_ids(
    udp_spec,
) -> None:
    tx, rx, plain = open_bus(udp_spec), open_bus(udp_spec), plain_bus(udp_spec)
    rx.set_filters(id_filters({0x06, 0x91, 0x101}))  # a fixint, a uint8 and a uint16 in msgpack
    assert rx.accepted_ids == {0x06, 0x91, 0x101}  # in the kernel, not python-can's software
    sent = [
        frame(0x7F0, data=b"12"),  # dropped
        can.Message(arbitration_id=0x7F0, data=b"12", is_extended_id=True),
        frame(0x7F0, is_remote_frame=True),
        frame(0x7F0, is_error_frame=True),
        frame(0x05, data=b"1"),  # dropped
        frame(0x06, data=b"1"),
        frame(0x90, data=b"1"),  # dropped
        frame(0x91, data=b"1"),
        frame(0x7F0, data=b"12", timestamp=3),  # an int timestamp: another layout, kept
    ]
    try:
        for msg in sent:
            tx.send(msg)
        plain.send(frame(0x7F0, data=b"xx"))  # python-can's datagram: dropped as well
        plain.send(frame(0x101, data=b"xx"))
        tx.send(frame(0x7F0, data=bytes(12), is_fd=True))  # FD: kept (a node rejects it)
        tx.send(frame(0x7F0, data=b"1", channel="can1"))  # another layout: kept
        valid = pack_message(frame(0x7F0, data=b"12"))
        mismatch = msgpack.packb({**msgpack.unpackb(valid), "dlc": 3}, use_bin_type=True)
        raw = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
        for datagram in (b"\x01\x02 not msgpack", valid + b"\x00", mismatch, valid[:-1], valid):
            raw.sendto(datagram, (udp_spec.channel, udp_spec.options["port"]))
        raw.close()
        got = [
            m if isinstance(m, str) else (m.arbitration_id, m.is_extended_id, m.is_remote_frame,
                                          m.is_error_frame)
            for m in drain(rx)
        ]  # fmt: skip
        assert got == [
            (0x7F0, True, False, False),
            (0x7F0, False, True, False),
            (0x7F0, False, False, True),
            (0x06, False, False, False),
            (0x91, False, False, False),
            (0x7F0, False, False, False),
            (0x101, False, False, False),
            (0x7F0, False, False, False),  # FD
            (0x7F0, False, False, False),  # a channel
            "undecodable datagram",
            "undecodable datagram",  # a byte after the map
            "invalid message datagram",  # dlc 3 with 2 bytes
            "undecodable datagram",  # cut short
        ]  # and the valid one, sent raw: dropped
    finally:
        for bus in (tx, rx, plain):
            bus.shutdown()


def test_only_wake_frames_end_a_wait_and_every_frame_comes_once_in_order(udp_spec) -> None:
    tx, rx = open_bus(udp_spec), open_bus(udp_spec)
    rx.wake_on({0x081})
    try:
        tx.send(frame(0x200, data=b"\x01"))
        t0 = time.monotonic()
        assert rx.recv(0.0).arbitration_id == 0x200  # queued: read at once
        late = threading.Timer(0.05, tx.send, args=(frame(0x201, data=b"\x02"),))
        late.start()
        assert rx.recv(0.4).arbitration_id == 0x201  # came at 0.05 s, read at the end
        assert time.monotonic() - t0 >= 0.35
        late.join()
        ring = threading.Timer(0.05, lambda: [tx.send(frame(i, data=b"\x03")) for i in (
            0x080, 0x081)])  # fmt: skip
        ring.start()
        t0 = time.monotonic()
        assert [rx.recv(30.0).arbitration_id for _ in range(2)] == [0x080, 0x081]
        assert time.monotonic() - t0 < 25.0  # the doorbell woke it, not the timeout
        ring.join()
        ids = [0x081 if i % 3 == 0 else 0x200 + i for i in range(300)]
        for i, frame_id in enumerate(ids):
            tx.send(frame(frame_id, data=i.to_bytes(2, "little")))
        got = drain(rx)
        assert [int.from_bytes(m.data, "little") for m in got] == list(range(300))
        assert [m.arbitration_id for m in got] == ids
    finally:
        tx.shutdown()
        rx.shutdown()


def test_wake_ids_must_be_accepted_ids(udp_spec) -> None:
    bus = open_bus(udp_spec)
    try:
        bus.set_filters(id_filters({0x100}))
        with pytest.raises(ValueError, match="waking ids not accepted"):
            bus.wake_on({0x100, 0x101})
        bus.wake_on({0x100})
        with pytest.raises(ValueError, match="waking ids not accepted"):
            bus.set_filters(id_filters({0x101}))
        bus.wake_on(None)
        assert isinstance(bus, HostUdpBus) and not bus.wake_ids
    finally:
        bus.shutdown()


def test_the_filter_takes_standard_ids_only() -> None:
    with pytest.raises(ValueError, match="no standard"):
        filter_program(None, {0x800})
    with pytest.raises(ValueError, match="at most"):
        filter_program(None, range(MAX_IDS + 1))
    assert len(filter_program(1234, {0x100})) % 8 == 0


def test_each_process_wakes_for_the_last_frame_of_what_it_waits_for(protocol) -> None:
    from hil.node.adapters import build_adapter
    from hil.scenario.load import load_scenario
    from hil.transport.wakeup import listened_ids, node_filters, recorder_wake_ids, wake_ids

    scenario = load_scenario("launch_flat")
    ids = {name: protocol.spec(name).frame_id for name in protocol.specs}
    expected = {
        "ecu": ({"HIL_TickAuth"}, {"HIL_Tick"}),
        "tcu": ({"HIL_TickAuth", "ECU_EngineStatusAuth"}, {"HIL_Tick", "ECU_EngineStatus"}),
        "plant": (
            {"ECU_EngineStatusAuth", "TCU_ClutchCmd", "HIL_LogAckAuth"},
            {"ECU_EngineStatus", "TCU_ClutchCmd", "HIL_LogAck"},
        ),
    }
    for role, (secured, plain) in expected.items():
        adapter = build_adapter(role, scenario)
        for authenticated, names in ((True, secured), (False, plain)):
            got = wake_ids(protocol, adapter, authenticated, log_ack=role == "plant")
            assert got == {ids[n] for n in names}, (role, authenticated)
        listened = {*protocol.received_by(role.upper()), *protocol.sent_by(role.upper())}
        assert listened_ids(protocol, role) == {ids[n] for n in listened}
        assert node_filters(protocol, role) == id_filters(listened_ids(protocol, role))
        assert wake_ids(protocol, adapter, True, log_ack=role == "plant") <= {
            ids[n] for n in listened
        }
    assert ids["HIL_Truth"] not in listened_ids(protocol, "ECU")
    recorder = recorder_wake_ids(protocol, True)
    assert {ids["TCU_Diag"], ids["ECU_EngineStatus"], ids["HIL_TickAuth"]} <= recorder
    assert ids["PLANT_Driveline"] not in recorder and ids["HIL_Tick"] not in recorder
