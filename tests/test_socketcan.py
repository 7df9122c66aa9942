"""SocketCAN (vcan0): run where vcan0 exists (`make vcan`, or inside `make test-vcan`), skipped elsewhere."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import pytest

from hil.analysis.decode import decode_log
from hil.protocol import Receiver, RejectReason, Sender
from hil.run.monitor import monitor, selftest
from hil.transport.spec import BusConfigError, open_bus, resolve_bus

pytestmark = pytest.mark.socketcan
DBC = Path(__file__).resolve().parents[1] / "dbc" / "clutch_hil.dbc"


def test_two_processes_exchange_frames_over_vcan0(protocol, vcan_spec, tmp_path) -> None:
    log = tmp_path / "vcan0.log"
    result = selftest(vcan_spec, protocol, cycles=5, log_path=str(log))
    assert result.ok, result.text()
    summary = decode_log(log, protocol)
    assert summary.frames == result.sent and summary.problems == 0, summary.text()
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
        input=log.read_text(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0 and "Unknown frame id" not in proc.stdout
    assert len(proc.stdout.splitlines()) == result.sent


def test_bad_frames_on_vcan0_are_rejected_not_fatal(protocol, vcan_spec) -> None:
    tx = open_bus(vcan_spec)
    rx = open_bus(vcan_spec)
    try:
        sender = Sender(protocol)
        good = sender.message("PLANT_Crank", {"CrankSpeed": 83.8})
        corrupt = can.Message(
            arbitration_id=good.arbitration_id,
            data=bytes([good.data[0] ^ 1, *good.data[1:]]),
            is_extended_id=False,
        )
        for frame in (
            good,
            corrupt,
            good,
            can.Message(
                arbitration_id=protocol.spec("PLANT_Crank").frame_id,
                data=b"\x00",
                is_extended_id=False,
            ),
        ):
            tx.send(frame)
        receiver = Receiver(protocol, ["PLANT_Crank"])
        for _ in range(4):
            msg = rx.recv(5.0)
            assert msg is not None, "frame lost on vcan0"
            receiver.accept(msg)
        assert receiver.stats.accepted == 1
        assert receiver.stats.rejected == {
            RejectReason.CRC: 1,
            RejectReason.COUNTER_REPEATED: 1,
            RejectReason.LENGTH: 1,
        }
    finally:
        tx.shutdown()
        rx.shutdown()


def test_monitor_records_a_vcan0_capture(protocol, vcan_spec, tmp_path) -> None:
    tx = open_bus(vcan_spec)
    try:
        import threading

        log = tmp_path / "cap.log"
        result = {}
        t = threading.Thread(
            target=lambda: result.setdefault(
                "stats", monitor(vcan_spec, protocol, duration_s=20.0, max_frames=10, log_path=log)
            )
        )
        t.start()
        import time

        time.sleep(1.0)
        sender = Sender(protocol)
        for k in range(10):
            tx.send(sender.message("PLANT_Crank", {"CrankSpeed": 80.0 + k}))
        t.join(30.0)
        assert result["stats"].frames == 10
        assert decode_log(log, protocol).decoded == 10
    finally:
        tx.shutdown()


def test_missing_socketcan_interface_is_a_clear_error() -> None:
    with pytest.raises(BusConfigError, match="vcan9"):
        open_bus(resolve_bus("socketcan", "vcan9"))


def test_lockstep_launch_on_vcan0_equals_the_in_process_sim(protocol, vcan_spec, tmp_path) -> None:
    from hil.analysis.report import load_trace, trace_differences
    from hil.run.processes import run_processes
    from hil.run.sim import simulate
    from hil.scenario.load import load_scenario

    short = ["run.duration_s=2.5"]  # through the launch request (2.0 s) into the slip phase
    # the same run id in both (HIL_Tick carries it): the frames are then the same
    simulate(load_scenario("launch_flat", short), tmp_path / "sim", seed=2, run_id=4242)
    result = run_processes(
        "launch_flat",
        short,
        vcan_spec,
        tmp_path / "vcan",
        clock="lockstep",
        seed=2,
        out=None,
        start_timeout_s=240.0,
        run_id=4242,
    )
    assert result.steps == 250
    diffs = trace_differences(tmp_path / "sim" / "bus.log", tmp_path / "vcan" / "bus.log", protocol)
    assert diffs == [], "lockstep trace on vcan0 differs from hil sim:\n" + "\n".join(diffs)
    states = load_trace(tmp_path / "vcan" / "bus.log", protocol).series["TCU_ClutchCmd"]["TcuState"]
    assert states.max() >= 1, "the launch did not start"
