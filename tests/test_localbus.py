"""The copy-free in-process bus of `hil sim` (hil.transport.local)."""

from __future__ import annotations

import threading
import time

import can
import pytest

from hil.transport.filters import id_filters
from hil.transport.local import LocalBus, LocalChannel


def frame(i: int, data: bytes = b"\x01\x02") -> can.Message:
    return can.Message(arbitration_id=i, data=data, is_extended_id=False)


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0.0)) is not None:
        out.append(msg)
    return out


def test_every_other_bus_gets_every_frame_in_send_order_and_the_sender_none() -> None:
    channel = LocalChannel()
    a, b, c = channel.bus(), channel.bus(), channel.bus()
    try:
        for i in range(5):
            a.send(frame(0x100 + i))
        c.send(frame(0x200))
        a.send(frame(0x105))
        assert [m.arbitration_id for m in drain(b)] == [
            0x100,
            0x101,
            0x102,
            0x103,
            0x104,
            0x200,
            0x105,
        ]
        assert [m.arbitration_id for m in drain(c)] == [0x100, 0x101, 0x102, 0x103, 0x104, 0x105]
        assert [m.arbitration_id for m in drain(a)] == [0x200]
        assert b.recv(0.0) is None
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_one_shared_message_per_frame_and_the_senders_message_untouched() -> None:
    t = iter([1.5, 2.5])
    channel = LocalChannel(name="sim", clock=lambda: next(t))
    a, b, c = channel.bus(), channel.bus(), channel.bus()
    sent = frame(0x321, b"\xaa\xbb\xcc")
    a.send(sent)
    got_b, got_c = b.recv(0.0), c.recv(0.0)
    assert got_b is got_c, "the receivers share one message object"
    assert got_b is not sent
    assert (got_b.arbitration_id, bytes(got_b.data), got_b.dlc) == (0x321, b"\xaa\xbb\xcc", 3)
    assert (got_b.timestamp, got_b.channel, got_b.is_rx) == (1.5, "sim", True)
    assert (sent.timestamp, sent.channel, sent.is_rx) == (0.0, None, True)
    sent.data[0] = 0  # the sender reusing its buffer does not reach what was delivered
    assert got_b.data[0] == 0xAA
    for bus in (a, b, c):
        bus.shutdown()


def test_preserve_timestamps_keeps_the_frames_own_time() -> None:
    channel = LocalChannel(clock=lambda: 99.0)
    a, b = channel.bus(preserve_timestamps=True), channel.bus()
    msg = frame(0x10)
    msg.timestamp = 4.25
    a.send(msg)
    b.send(frame(0x11))
    assert a.recv(0.0).timestamp == 99.0
    assert b.recv(0.0).timestamp == 4.25
    a.shutdown()
    b.shutdown()


def test_receive_own_messages_as_python_can_virtual() -> None:
    channel = LocalChannel()
    a, b = channel.bus(receive_own_messages=True), channel.bus()
    a.send(frame(0x42))
    own, other = a.recv(0.0), b.recv(0.0)
    assert own is not None and other is not None
    assert own.arbitration_id == other.arbitration_id == 0x42
    assert own.is_rx is False and other.is_rx is True
    # the same behaviour as python-can's own virtual bus
    va = can.Bus(interface="virtual", channel="test-localbus-own", receive_own_messages=True)
    vb = can.Bus(interface="virtual", channel="test-localbus-own")
    try:
        va.send(frame(0x42))
        assert va.recv(1.0).is_rx is False and vb.recv(1.0).is_rx is True
    finally:
        va.shutdown()
        vb.shutdown()
    a.shutdown()
    b.shutdown()


def test_filters_as_python_can() -> None:
    channel = LocalChannel()
    a = channel.bus()
    b = channel.bus(can_filters=[{"can_id": 0x200, "can_mask": 0x7F0, "extended": False}])
    for i in (0x100, 0x201, 0x300, 0x20F):
        a.send(frame(i))
    got = [b.recv(0.1) for _ in range(2)]
    assert [m.arbitration_id for m in got] == [0x201, 0x20F]
    assert b.recv(0.0) is None
    a.shutdown()
    b.shutdown()


def test_shutdown_leaves_the_channel_and_closed_buses_raise() -> None:
    channel = LocalChannel()
    a, b = channel.bus(), channel.bus()
    b.send(frame(0x1))
    a.shutdown()
    assert channel.buses == (b,)
    b.send(frame(0x2))  # nobody else listens: fine
    with pytest.raises(can.CanOperationError, match="closed bus"):
        a.recv(0.0)
    with pytest.raises(can.CanOperationError, match="closed bus"):
        a.send(frame(0x3))
    a.shutdown()  # twice is fine
    b.shutdown()
    assert channel.buses == ()


def test_recv_waits_for_a_frame_from_another_thread_and_times_out_otherwise() -> None:
    channel = LocalChannel()
    a, b = channel.bus(), channel.bus()
    t0 = time.monotonic()
    assert b.recv(0.05) is None
    assert time.monotonic() - t0 >= 0.04
    timer = threading.Timer(0.05, lambda: a.send(frame(0x77)))
    timer.start()
    try:
        msg = b.recv(5.0)
    finally:
        timer.join(5.0)
    assert msg is not None and msg.arbitration_id == 0x77
    a.shutdown()
    b.shutdown()


def test_shutdown_wakes_a_waiting_recv() -> None:
    channel = LocalChannel()
    a = channel.bus()
    errors: list[BaseException] = []

    def wait() -> None:
        try:
            a.recv(10.0)
        except can.CanOperationError as exc:
            errors.append(exc)

    waiter = threading.Thread(target=wait)
    waiter.start()
    time.sleep(0.05)
    a.shutdown()
    waiter.join(5.0)
    assert not waiter.is_alive()
    assert len(errors) == 1 and "closed" in str(errors[0])


def test_a_full_queue_is_a_clear_error_and_the_other_buses_still_get_the_frame() -> None:
    channel = LocalChannel()
    a, slow, fast = channel.bus(), channel.bus(rx_queue_size=2), channel.bus()
    a.send(frame(0x1))
    a.send(frame(0x2))
    with pytest.raises(
        can.CanOperationError, match=r"0x3 not delivered to local bus 1 .*queue full: 2 frames"
    ):
        a.send(frame(0x3))
    assert [m.arbitration_id for m in drain(fast)] == [0x1, 0x2, 0x3]
    assert [m.arbitration_id for m in drain(slow)] == [0x1, 0x2]
    a.send(frame(0x4))  # read again: room again
    assert slow.recv(0.0).arbitration_id == 0x4
    for bus in (a, slow, fast):
        bus.shutdown()


def test_bad_arguments_name_what_is_wrong() -> None:
    with pytest.raises(TypeError, match="LocalChannel or a name"):
        LocalBus(4.2)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="rx_queue_size=0"):
        LocalChannel().bus(rx_queue_size=0)


def test_copy_on_send_false_delivers_the_sent_object_itself_stamped() -> None:
    channel = LocalChannel(name="sim", clock=lambda: 7.5)
    a, b, c = channel.bus(copy_on_send=False), channel.bus(), channel.bus()
    sent = frame(0x55)
    sent.is_rx = False
    a.send(sent)
    got_b, got_c = b.recv(0.0), c.recv(0.0)
    assert got_b is sent and got_c is sent
    assert (sent.timestamp, sent.channel, sent.is_rx) == (7.5, "sim", True)
    assert a.recv(0.0) is None
    for bus in (a, b, c):
        bus.shutdown()


def test_the_acceptance_filter_keeps_other_standard_ids_out_and_counts_them() -> None:
    channel = LocalChannel()
    a, b, c = channel.bus(), channel.bus(), channel.bus()
    try:
        b.set_filters(id_filters({0x100, 0x300}))  # exact ids: the acceptance filter
        for i in (0x100, 0x200, 0x300, 0x400):
            a.send(frame(i))
        a.send(can.Message(arbitration_id=0x200, data=b"\x01", is_extended_id=True))
        a.send(can.Message(arbitration_id=0x200, is_error_frame=True, is_extended_id=False))
        got = drain(b)
        assert [(m.arbitration_id, m.is_extended_id, m.is_error_frame) for m in got] == [
            (0x100, False, False),
            (0x300, False, False),
            (0x200, True, False),  # extended, error and remote frames always reach the node
            (0x200, False, True),
        ]
        assert b.filtered == 2
        assert len(drain(c)) == 6 and c.filtered == 0  # no filter: every frame
        b.set_filters(None)
        a.send(frame(0x400))
        assert [m.arbitration_id for m in drain(b)] == [0x400]
        b.set_filters([{"can_id": 0x100, "can_mask": 0x700, "extended": False}])  # a mask
        for i in (0x150, 0x250):
            a.send(frame(i))
        assert [m.arbitration_id for m in drain(b)] == [0x150]  # python-can's software filter
        assert b.filtered == 2
    finally:
        for bus in (a, b, c):
            bus.shutdown()
