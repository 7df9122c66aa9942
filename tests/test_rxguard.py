"""No crash from the bus: `hil.transport.guard.GuardedBus` and a run that garbage is sent into."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import threading
import time

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from hil.transport.guard import REOPEN_AFTER, BusBrokenError, GuardedBus, RxError
from hil.transport.spec import open_bus
from hil.transport.udp import DatagramError


class ScriptedBus:
    """A bus whose `recv` returns or raises the items of a script, then None."""

    def __init__(self, script: list[object]) -> None:
        self.script = list(script)
        self.closed = False

    def recv(self, timeout: float | None = None) -> can.Message | None:  # noqa: ARG002
        if not self.script:
            return None
        item = self.script.pop(0)
        if isinstance(item, BaseException):
            raise item
        return item  # type: ignore[return-value]

    def shutdown(self) -> None:
        self.closed = True


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


FRAME = can.Message(arbitration_id=0x0C0, data=bytes(8), is_extended_id=False)
ERROR = can.Message(arbitration_id=0x4, is_error_frame=True, is_extended_id=False)


def test_bad_datagrams_and_error_frames_are_counted_and_skipped() -> None:
    said: list[str] = []
    bus = ScriptedBus(
        [
            DatagramError("undecodable datagram", "9 bytes"),
            can.CanOperationError("could not unpack received message"),  # python-can's own
            DatagramError("invalid message datagram", "id too large"),
            ERROR,
            FRAME,
        ]
    )
    guard = GuardedBus(bus, name="test", say=said.append)  # type: ignore[arg-type]
    assert guard.recv(1.0) is FRAME  # everything before it skipped within one call
    assert guard.summary() == {
        "undecodable datagram": 2,
        "invalid message datagram": 1,
        "error frame": 1,
    }
    assert guard.recv(0.0) is None
    # one console line per kind (rate-limited), naming the bus
    assert len(said) == 3 and all(line.startswith("bus test: ") for line in said), said


def test_a_recorder_keeps_error_frames() -> None:
    guard = GuardedBus(ScriptedBus([ERROR]), name="rec", pass_error_frames=True)  # type: ignore[arg-type]
    assert guard.recv(0.0) is ERROR
    assert guard.errors[RxError.ERROR_FRAME] == 1


def test_a_bus_that_keeps_failing_is_reopened_with_back_off_then_given_up() -> None:
    clock = FakeClock()
    opened: list[ScriptedBus] = []

    def reopen() -> ScriptedBus:
        opened.append(ScriptedBus([OSError("ENETDOWN")] * 100))
        return opened[-1]

    first = ScriptedBus([can.CanOperationError("bus off")] * 100)
    guard = GuardedBus(
        first,  # type: ignore[arg-type]
        name="can0",
        reopen=reopen,  # type: ignore[arg-type]
        broken_timeout_s=5.0,
        clock=clock,
        sleep=clock.sleep,
    )
    for _ in range(REOPEN_AFTER - 1):  # a few errors: no reopen yet, no wait
        assert guard.recv(0.0) is None
    assert not opened and clock.t == 0.0
    with pytest.raises(BusBrokenError, match=r"bus can0 failed for .* last error: ENETDOWN"):
        for _ in range(100):
            guard.recv(0.0)
    assert first.closed and len(opened) >= 2
    assert guard.errors[RxError.REOPENED] == len(opened)
    waits = clock.t
    assert 5.0 < waits < 5.0 + 2.0 + 1e-9  # back-off doubling up to 2 s, bounded by the timeout


def test_a_good_receive_ends_the_failure_streak() -> None:
    clock = FakeClock()
    script: list[object] = []
    for _ in range(50):  # fails, recovers, fails, ...: never broken for long
        script += [OSError("glitch"), OSError("glitch"), FRAME]
    guard = GuardedBus(
        ScriptedBus(script),  # type: ignore[arg-type]
        name="x",
        broken_timeout_s=0.5,
        clock=clock,
        sleep=clock.sleep,
    )
    got = [guard.recv(0.0) for _ in range(150)]
    assert got.count(FRAME) == 50
    assert guard.errors[RxError.RECEIVE_ERROR] == 100 and clock.t == 0.0


def test_the_host_bus_tells_undecodable_from_invalid_datagrams(udp_spec) -> None:
    rx = open_bus(udp_spec)
    tx = _garbage_socket()
    try:
        target = (udp_spec.channel, udp_spec.options["port"])
        tx.sendto(b"\x00garbage!", target)
        tx.sendto(_packed(arbitration_id=2**29 + 5, is_extended_id=True), target)
        kinds = []
        for _ in range(2):
            with pytest.raises(DatagramError) as info:
                rx.recv(2.0)
            kinds.append(info.value.kind)
        assert kinds == ["undecodable datagram", "invalid message datagram"]
    finally:
        tx.close()
        rx.shutdown()


# -- garbage sent into a whole run ----------------------------------------------------------------
def _garbage_socket() -> socket.socket:
    """A UDP socket that sends as python-can's bus does, with hop limit 0: never off this host."""
    sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, struct.pack("@i", 0))
    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
    return sock


def _packed(**fields: object) -> bytes:
    frame = {
        "timestamp": 0.0,
        "arbitration_id": 0x123,
        "is_extended_id": False,
        "is_remote_frame": False,
        "is_error_frame": False,
        "channel": None,
        "dlc": 0,
        "data": b"",
        "is_fd": False,
        "bitrate_switch": False,
        "error_state_indicator": False,
        **fields,
    }
    if "data" in fields and "dlc" not in fields:
        frame["dlc"] = len(fields["data"])  # type: ignore[arg-type]
    return msgpack.packb(frame, use_bin_type=True)


GARBAGE = {
    "non-msgpack datagram": b"\x00garbage!",
    "msgpack, not a map": msgpack.packb([1, 2, 3]),
    "msgpack map, not a frame": msgpack.packb({"spam": 1}),
    "extended id >= 2^29": _packed(arbitration_id=2**29 + 5, is_extended_id=True, data=b"\x01"),
    "error frame with id >= 2^29": _packed(
        arbitration_id=2**29 + 4, is_extended_id=True, is_error_frame=True
    ),
    "error frame": pack_message(can.Message(arbitration_id=0x4, is_error_frame=True)),
    "remote frame": pack_message(
        can.Message(arbitration_id=0x0C0, is_remote_frame=True, dlc=8, is_extended_id=False)
    ),
    "FD frame": pack_message(
        can.Message(arbitration_id=0x100, data=bytes(12), is_fd=True, is_extended_id=False)
    ),
    "wrong length": pack_message(
        can.Message(arbitration_id=0x200, data=b"\x01\x02\x03", is_extended_id=False)
    ),
    "unknown id": pack_message(can.Message(arbitration_id=0x555, data=b"", is_extended_id=False)),
}


OWN_GARBAGE = {
    "ecu": ("0x0C0 ECU_EngineStatus", "not a classic data frame"),  # the remote frame
    "tcu": ("0x100 TCU_ClutchCmd", "not a classic data frame"),  # the FD frame
    "plant": ("0x200 PLANT_Driveline", "rejected: wrong length"),
}


@pytest.mark.slow
def test_a_run_survives_every_kind_of_garbage(udp_spec, tmp_path) -> None:
    run_dir = tmp_path / "garbage"
    cmd = [sys.executable, "-m", "hil", "run", "launch_flat", "--clock", "lockstep"]
    cmd += ["--out", str(run_dir), *udp_spec.to_cli_args()]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sent = {"rounds": 0}
    stop = threading.Event()

    def spray() -> None:
        sock = _garbage_socket()
        target = (udp_spec.channel, udp_spec.options["port"])
        ready = run_dir / "nodes" / "plant.start"  # the plant's go: every node listens
        try:
            deadline = time.monotonic() + 120
            while not ready.exists() and not stop.is_set() and time.monotonic() < deadline:
                time.sleep(0.01)
            while not stop.is_set() and sent["rounds"] < 200:
                for datagram in GARBAGE.values():
                    sock.sendto(datagram, target)
                sent["rounds"] += 1
                time.sleep(0.01)
        finally:
            sock.close()

    thread = threading.Thread(target=spray, daemon=True)
    thread.start()
    try:
        out, err = proc.communicate(timeout=300)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        thread.join(5)
    assert proc.returncode == 0, err
    assert sent["rounds"] >= 20, "the garbage went out too late to mean anything"
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["lockup_reached"] and metrics["stalled"] is False, metrics
    assert set(metrics["intruders"]) == {"ecu", "tcu", "plant"}, metrics["intruders"]
    for role in ("ecu", "tcu", "plant", "recorder"):
        stats = json.loads((run_dir / "nodes" / f"{role}.json").read_text())
        errors = stats["rx_errors"]
        # each round has 1 small-id error frame, 2 undecodable and 3 invalid datagrams
        rounds = errors.get("error frame", 0)
        assert rounds >= 20, (role, errors)  # the run was under fire for a while
        assert abs(errors.get("undecodable datagram", 0) - 2 * rounds) <= 4, (role, errors)
        assert abs(errors.get("invalid message datagram", 0) - 3 * rounds) <= 6, (role, errors)
        if role != "recorder":
            rejected = stats["rx_rejected"]  # the remote and the FD frame
            # a frame of the node's own id that it did not send is an intruder (only counted:
            # no receiver takes it), any other is rejected
            own, kind = OWN_GARBAGE[role]
            intruders = stats["intruders"][own]
            assert intruders == {kind: intruders[kind]} and intruders[kind] >= rounds - 2, stats
            not_classic = rejected.get("extended, remote, error or FD frame", 0)
            assert not_classic >= (2 - (role != "plant")) * rounds - 4, (role, rejected)
            # a standard data frame of an id the node does not listen to (0x555) never reaches
            # it: its acceptance filter (hil.transport.filters) drops it in the kernel
            assert rejected.get("unknown id", 0) == 0, (role, rejected)
            assert stats["reply_timeouts"] == 0, (role, stats)
    assert " 555#" in (run_dir / "bus.log").read_text()  # the recorder takes every frame
    # every node said so on its console, and went on
    for role in ("ecu", "tcu", "plant"):
        console = (run_dir / "nodes" / f"{role}.txt").read_text()
        assert "undecodable datagram" in console and "going on" in console, console


def test_the_guard_is_a_python_can_bus_that_sends_straight_to_its_bus() -> None:
    from hil.transport.local import LocalChannel

    channel = LocalChannel()
    inner, other = channel.bus(), channel.bus()
    guard = GuardedBus(inner, name="local")
    try:
        assert isinstance(guard, can.BusABC) and guard.send == inner.send  # no hop
        guard.set_filters([{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}])
        assert inner.filters == guard.filters  # the filters are the wrapped bus's
        for frame_id in (0x122, 0x123):
            other.send(can.Message(arbitration_id=frame_id, is_extended_id=False))
        got = guard.recv(1.0)
        assert got is not None and got.arbitration_id == 0x123 and guard.recv(0.0) is None

        class Counting(GuardedBus):
            sent = 0

            def send(self, msg: can.Message, timeout: float | None = None) -> None:
                self.sent += 1
                super().send(msg, timeout)

        counting = Counting(other, name="counting")
        counting.send(can.Message(arbitration_id=0x123, is_extended_id=False))
        assert counting.sent == 1  # a subclass's own send is kept (the fault ports')
    finally:
        inner.shutdown()
        other.shutdown()
