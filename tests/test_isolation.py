"""Isolation and detection: a private bus per run, a listen before the start, another rig and
intruders during a run."""

from __future__ import annotations

import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from hil.node.foreign import ForeignRigError, Intruders, IntrusionError, OwnFrames
from hil.protocol import Protocol, Sender
from hil.protocol.messages import EcuEngineStatus, HilTick
from hil.protocol.values import RunState
from hil.transport.isolation import BusInUseError, listen, private_bus
from hil.transport.ports import port_range
from hil.transport.spec import BusSpec, resolve_bus


def _garbage_socket() -> socket.socket:
    """A UDP socket that sends as python-can's bus does, with hop limit 0: never off this host."""
    sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, struct.pack("@i", 0))
    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
    return sock


def test_a_run_gets_a_private_port_unless_the_bus_was_given(monkeypatch) -> None:
    monkeypatch.setattr("hil.transport.spec.vcan0_exists", lambda: False)
    monkeypatch.setattr("hil.transport.spec._configured", lambda: {})
    default = resolve_bus()
    ports = {private_bus(default, given=False).options["port"] for _ in range(5)}
    lo, hi = port_range()  # 49152-65534 unless CLUTCH_HIL_PORTS says otherwise
    assert all(lo <= p <= hi for p in ports) and len(ports) > 1
    assert private_bus(default, given=False).options["hop_limit"] == 0
    assert "private" in private_bus(default, given=False).describe()
    assert private_bus(default, given=True) == default
    explicit = resolve_bus("udp_multicast", port=43113)
    assert private_bus(explicit, given=False) == explicit  # from the command line: as given
    vcan = BusSpec("socketcan", "vcan0", reason="vcan0 exists")
    assert private_bus(vcan, given=False) == vcan


def _keep_sending(spec: BusSpec, frames: Callable[[int], list[can.Message]], stop: threading.Event):
    def run() -> None:
        sock = _garbage_socket()
        k = 0
        try:
            while not stop.is_set():
                for msg in frames(k):
                    sock.sendto(pack_message(msg), (spec.channel, spec.options["port"]))
                k += 1
                time.sleep(0.01)
        finally:
            sock.close()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_listen_refuses_a_tick_stream_and_the_run_s_own_messages(udp_spec, protocol) -> None:
    assert not listen(udp_spec, protocol, ["ECU", "TCU", "PLANT"], 0.2)  # a quiet bus
    sender = Sender(protocol)
    stop = threading.Event()
    thread = _keep_sending(
        udp_spec, lambda k: [sender.message(HilTick(k, RunState.RUNNING, 4711))], stop
    )
    try:
        with pytest.raises(BusInUseError, match=r"HIL_Tick x\d+ \(run id 4711\)"):
            listen(udp_spec, protocol, ["ECU", "TCU", "PLANT"], 0.3)
    finally:
        stop.set()
        thread.join(5)


def test_listen_expects_a_bench_node_s_frames(udp_spec, protocol) -> None:
    tcu = Sender(protocol)
    frame = tcu.message("TCU_Diag", {s: 0 for s in _signals(protocol, "TCU_Diag")})
    stop = threading.Event()
    thread = _keep_sending(udp_spec, lambda k: [frame], stop)
    try:
        assert not listen(udp_spec, protocol, ["ECU", "PLANT"], 0.3)  # a bench TCU: expected
        with pytest.raises(BusInUseError, match="TCU_Diag"):
            listen(udp_spec, protocol, ["ECU", "TCU", "PLANT"], 0.3)
    finally:
        stop.set()
        thread.join(5)


def _signals(protocol: Protocol, name: str) -> list[str]:
    message = protocol.database.get_message_by_name(name)
    return [
        s.name
        for s in message.signals
        if s.name not in ("CRC", "AliveCounter", "Freshness", "Mac", "Epoch")
    ]


def test_own_frames_are_echoes_once_and_a_copy_is_foreign(protocol) -> None:
    own = OwnFrames()
    sender = Sender(protocol)
    frames = [
        sender.message(EcuEngineStatus(False, True, True, 10.0, 80.0, 5.0, False)) for _ in range(2)
    ]
    for msg in frames:
        own.sent(msg)
    assert own.is_echo(frames[1]) and own.is_echo(frames[0])
    assert not own.is_echo(frames[0])  # a replay of an echoed frame
    intruders = Intruders(protocol, "ECU", protocol.sent_by("ECU"))
    with pytest.raises(IntrusionError, match="PLANT, TCU could have taken it"):
        intruders.judge(frames[0])
    short = can.Message(arbitration_id=0x0C0, data=b"\x00", is_extended_id=False)
    assert intruders.judge(short) == "rejected: wrong length"
    assert intruders.summary() == {
        "0x0C0 ECU_EngineStatus": {"rejected: wrong length": 1, "valid frame": 1}
    }
    plant = Intruders(protocol, "PLANT", protocol.sent_by("PLANT"))
    with pytest.raises(ForeignRigError, match="second tick stream"):
        plant.judge(Sender(protocol).message(HilTick(1, RunState.RUNNING, 1)))


def test_the_echo_window_counts_frames_and_keeps_newer_copies_pending() -> None:
    """A starved node reads its echoes late: the window is frames, not seconds; a copy that
    leaves the window takes no newer identical copy with it."""

    def frame(i: int) -> can.Message:
        return can.Message(arbitration_id=0x100, data=bytes([i]), is_extended_id=False)

    own = OwnFrames(window=3)
    own.sent(frame(1))
    assert own.is_echo(frame(1))
    for i in (1, 2, 3):  # the first copy of 1 leaves the window
        own.sent(frame(i))
    assert own.is_echo(frame(1)), "the second copy is still this node's"
    own = OwnFrames(window=2)
    for i in (1, 2, 3):  # 1 never came back and leaves
        own.sent(frame(i))
    assert not own.is_echo(frame(1)) and own.is_echo(frame(2)) and own.is_echo(frame(3))


# -- whole runs -----------------------------------------------------------------------------------
def _hil_run(
    spec: BusSpec, out: Path, *extra: str, clock: str = "lockstep"
) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "hil", "run", "launch_flat", "--clock", clock]
    cmd += ["--out", str(out), *spec.to_cli_args(), *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_started(run_dir: Path, proc: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 120
    while not (run_dir / "nodes" / "plant.start").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.02)


def _finish(proc: subprocess.Popen[str], timeout: float = 300) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_two_runs_given_one_bus_the_second_is_refused(udp_spec, tmp_path) -> None:
    # the first in real time, so that it still runs when the second starts
    first = _hil_run(udp_spec, tmp_path / "a", "--set", "run.duration_s=60", clock="realtime")
    try:
        _wait_started(tmp_path / "a", first)
        second = _hil_run(udp_spec, tmp_path / "b")
        _, err = _finish(second, 120)
        assert second.returncode != 0
        assert "already carries another rig's traffic: heard" in err and "HIL_Tick" in err, err
        assert not (tmp_path / "b" / "nodes" / "plant.json").exists()  # no node started
    finally:
        first.terminate()
        _finish(first, 60)


def _wait_first_tick(run_dir: Path, proc: subprocess.Popen[str]) -> None:
    """Until the run's log holds its first tick (the plant's listen is over)."""
    deadline = time.monotonic() + 120
    log = run_dir / "bus.log"
    while not (log.exists() and " 080#" in log.read_text()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no tick in the log"
        time.sleep(0.02)


def _during_run(
    udp_spec,
    run_dir: Path,
    frames: Callable[[int], list[can.Message]],
    *extra: str,
    fails=True,
    after_first_tick=False,
    wait_started=True,
) -> str:
    proc = _hil_run(udp_spec, run_dir, *extra)
    stop = threading.Event()
    try:
        if wait_started:
            _wait_started(run_dir, proc)
        if after_first_tick:
            _wait_first_tick(run_dir, proc)
        thread = _keep_sending(udp_spec, frames, stop)
        _, err = _finish(proc)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    thread.join(5)
    assert (proc.returncode != 0) == fails, err
    return err


@pytest.mark.slow
def test_a_forged_input_frame_ends_a_run_without_authentication(udp_spec, tmp_path) -> None:
    forger = Sender(Protocol())
    err = _during_run(
        udp_spec,
        tmp_path / "forged",
        lambda k: [forger.message(EcuEngineStatus(False, True, True, 300.0, 80.0, 300.0, False))],
        "--no-auth",
    )
    assert "ECU_EngineStatus (0x0C0) this node did not send" in err, err
    assert "could have taken it as input" in err, err


@pytest.mark.slow
def test_with_authentication_a_forged_input_frame_is_rejected_and_the_run_goes_on(
    udp_spec, tmp_path
) -> None:
    """A forged ECU_EngineStatus (an authentic frame of a secured I-PDU collection, without
    its crypto PDU): each rejected once by the TCU and the plant (``mac``), an intruder at the
    ECU, never fatal; the launch locks up."""
    import json

    forger = Sender(Protocol())
    run_dir = tmp_path / "forged"
    _during_run(
        udp_spec,
        run_dir,
        lambda k: [forger.message(EcuEngineStatus(False, True, True, 300.0, 80.0, 300.0, False))],
        "--set",
        "run.duration_s=4.5",  # the launch locks up at about 3.4 s
        fails=False,
    )
    nodes = {
        r: json.loads((run_dir / "nodes" / f"{r}.json").read_text())
        for r in ("ecu", "tcu", "plant")
    }
    # the forger sends every 10 ms of wall time: how many a lockstep run hears depends on the
    # machine (about 50-100 here), not on the rig
    heard = sum(nodes["ecu"]["intruders"]["0x0C0 ECU_EngineStatus"].values())
    assert heard >= 5, nodes["ecu"]["intruders"]
    for role in ("tcu", "plant"):
        rejected = nodes[role]["rx_rejected"]
        assert set(rejected) == {"mac"} and abs(rejected["mac"] - heard) <= 2, (
            role,
            rejected,
            heard,
        )
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["lockup_reached"] is True and metrics["stalled"] is False


@pytest.mark.slow
def test_another_rig_s_ticks_during_a_run_end_it_without_authentication(udp_spec, tmp_path) -> None:
    other = Sender(Protocol())
    err = _during_run(
        udp_spec,
        tmp_path / "rig",
        lambda k: [other.message(HilTick(k, RunState.RUNNING, 1))],
        "--no-auth",
        "--set",
        "run.duration_s=2",
    )
    assert "another rig" in err, err


@pytest.mark.slow
def test_with_authentication_foreign_ticks_after_the_first_are_only_counted(
    udp_spec, tmp_path
) -> None:
    """Another rig's ticks or forged ones (without the key they look alike) after the run's
    first tick: counted at the plant, rejected by the followers, the run goes on to exit 0."""
    import json

    other = Sender(Protocol())
    run_dir = tmp_path / "rig"
    _during_run(
        udp_spec,
        run_dir,
        lambda k: [other.message(HilTick(k, RunState.RUNNING, 1))],
        "--set",
        "run.duration_s=2",
        fails=False,
        after_first_tick=True,
    )
    plant = json.loads((run_dir / "nodes" / "plant.json").read_text())
    (counts,) = plant["intruders"].values()
    assert sum(counts.values()) >= 5, plant["intruders"]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["log_complete"] is True, metrics.get("missing_steps")


@pytest.mark.slow
def test_a_tick_heard_before_the_first_makes_the_rig_yield(udp_spec, tmp_path) -> None:
    """Before its first tick the plant listens (3 tick periods and a random back-off): a tick
    stream heard then, forged or another rig's, makes it yield, naming what it heard. The ticks
    flow from before the plant starts (and the parent's own listen is off): whatever the load,
    the plant's listen hears them."""
    other = Sender(Protocol())
    err = _during_run(
        udp_spec,
        tmp_path / "rig",
        lambda k: [other.message(HilTick(k, RunState.RUNNING, 1))],
        "--set",
        "run.duration_s=2",
        "--listen",
        "0",
        wait_started=False,
    )
    assert "heard a HIL_Tick of run id 1" in err and "this one yields" in err, err


def test_the_port_range_setting_confines_the_drawn_ports(monkeypatch, capsys, tmp_path) -> None:
    from hil.cli import main

    default = BusSpec("udp_multicast", options={"port": 43113, "hop_limit": 0}, reason="default")
    monkeypatch.setenv("CLUTCH_HIL_PORTS", "50100-50103")
    ports = {private_bus(default, given=False).options["port"] for _ in range(40)}
    assert ports <= set(range(50100, 50104)) and len(ports) > 1
    for bad in ("50103-50100", "x", "0-10", "50000", "60000-65535"):  # python-can: no 65535
        monkeypatch.setenv("CLUTCH_HIL_PORTS", bad)
        assert main(["run", "--set", "run.duration_s=0.1", "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert f"CLUTCH_HIL_PORTS={bad!r}: expected LO-HI" in err and "Traceback" not in err, err
