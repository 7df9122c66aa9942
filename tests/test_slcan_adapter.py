"""The TCU behind a USB-CAN adapter (the bench issue, item 1): python-can's own `slcan` driver
talks to the emulated Lawicel adapter (`hil.transport.slcan_adapter`) on a pseudo-terminal,
which is bridged to the host-local bus of the ECU and the plant (`hil node` processes, SecOC on
with a key file: the TCU joins through the adapter). A lockstep launch meets the launch goals
with a complete log; a realtime run of 3 s steps on the plant's clock; through a 115200-baud
UART adapter (which cannot carry the rig's traffic) the safe reactions come and every node ends
by itself within 2 s of the plant's end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.analysis.report import write_report
from hil.transport.slcan_adapter import SlcanAdapter, frame_line, parse_frame
from hil.transport.spec import open_bus

pytestmark = pytest.mark.slow

TIMEOUT_S = 180


def test_lawicel_lines_round_trip() -> None:
    for msg in (
        can.Message(arbitration_id=0x123, data=b"\x01\xab", is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE0, data=b"", is_extended_id=True),
        can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=3, is_extended_id=False),
    ):
        back = parse_frame(frame_line(msg))
        assert back is not None and back.equals(msg, timestamp_delta=None), (msg, back)
    assert frame_line(can.Message(arbitration_id=0x80, data=b"\x00\x11")) == b"T0000008020011"
    for bad in (b"t12", b"t1232AB", b"t8001", b"t12390000000000000000000", b"tXYZ0"):
        assert parse_frame(bad) is None, bad


def _key(tmp_path: Path) -> Path:
    path = tmp_path / "master.key"
    path.write_text(os.urandom(16).hex() + "\n")
    path.chmod(0o600)
    return path


def _bench(
    udp_spec, tmp_path: Path, clock: str, duration_s: float, baud: int | None, *tcu_args: str
) -> dict:
    """ECU and plant on the host-local bus, the TCU behind the adapter (with `tcu_args`); the
    bus logged."""
    key = _key(tmp_path)
    common = ["--clock", clock, "--key-file", str(key), "--set", f"run.duration_s={duration_s}"]
    if clock == "lockstep":
        common += ["--reply-timeout", "0.5"]

    def node(role: str, bus_args: list[str]) -> subprocess.Popen[bytes]:
        out = open(tmp_path / f"{role}.txt", "wb")  # noqa: SIM115  (closed with the process)
        cmd = [sys.executable, "-m", "hil", "node", role, *bus_args, *common]
        cmd += ["--stats", str(tmp_path / f"{role}.json")]
        cmd += ["--ready-file", str(tmp_path / f"{role}.ready")]
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)

    (tmp_path / "run").mkdir()
    logger_bus = open_bus(udp_spec)
    writer = can.Logger(str(tmp_path / "run" / "bus.log"))
    notifier = can.Notifier(logger_bus, [writer], timeout=0.05)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    bridge = open_bus(udp_spec)
    with SlcanAdapter(bridge, serial_baud=baud) as adapter:
        try:
            procs["ecu"] = node("ecu", udp_spec.to_cli_args())
            tcu_bus = ["-i", "slcan", "-c", adapter.path, "-b", "500000"]
            procs["tcu"] = node("tcu", [*tcu_bus, *tcu_args])
            deadline = time.monotonic() + TIMEOUT_S
            while not all((tmp_path / f"{r}.ready").exists() for r in procs):
                assert all(p.poll() is None for p in procs.values()), _consoles(tmp_path)
                assert time.monotonic() < deadline
                time.sleep(0.05)
            procs["plant"] = node("plant", udp_spec.to_cli_args())
            codes = {r: p.wait(TIMEOUT_S) for r, p in procs.items()}
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(5)
            notifier.stop()
            writer.stop()
            logger_bus.shutdown()
        stats = adapter.stats
    bridge.shutdown()
    nodes = {r: json.loads((tmp_path / f"{r}.json").read_text()) for r in procs}
    return {"codes": codes, "nodes": nodes, "adapter": stats, "folder": tmp_path / "run"}


def _consoles(tmp_path: Path) -> str:
    return "\n".join(p.read_text() for p in tmp_path.glob("*.txt"))


def test_a_lockstep_launch_with_the_tcu_behind_the_adapter(udp_spec, tmp_path) -> None:
    got = _bench(udp_spec, tmp_path, "lockstep", 4.5, None)
    assert got["codes"] == {"ecu": 0, "tcu": 0, "plant": 0}, _consoles(tmp_path)
    assert got["nodes"]["tcu"]["steps"] == got["nodes"]["plant"]["steps"] == 450
    assert got["adapter"].overflow == 0 and got["adapter"].errors == 0
    metrics = write_report(got["folder"], figures=False)
    (launch,) = metrics["launches"]
    assert launch["engagement_time_s"] <= 1.5 and launch["max_jerk_m_s3"] <= 10.0, launch
    assert metrics["stalled"] is False and metrics["lost_frames"] == 0, metrics["lost_frames"]


def test_a_realtime_run_with_the_tcu_behind_the_adapter(udp_spec, tmp_path) -> None:
    got = _bench(udp_spec, tmp_path, "realtime", 3.0, None)
    assert got["codes"] == {"ecu": 0, "tcu": 0, "plant": 0}, _consoles(tmp_path)
    tcu = got["nodes"]["tcu"]
    assert tcu["join"]["joined"] is True and tcu["last_tick_to_exit_s"] <= 2.0, tcu
    assert got["adapter"].to_bus > 250 and got["adapter"].overflow == 0  # its 3 s of commands


def test_a_slow_uart_adapter_safe_reactions_and_every_node_ends(udp_spec, tmp_path) -> None:
    """115200 baud carry about 11.5 kB/s; the rig's frames as Lawicel lines need about 40."""
    # the TCU loses the end-of-run tick and ends by its idle timeout: 0.3 s, so that the 2 s
    # bound below allows 5x its nominal exit on a loaded host
    got = _bench(udp_spec, tmp_path, "realtime", 3.0, 115_200, "--idle-timeout", "0.3")
    assert got["adapter"].overflow > 100, got["adapter"]  # dropped, counted, as real adapters
    consoles = _consoles(tmp_path)
    assert "timed out" in consoles, consoles  # the TCU's inputs: its safe reaction
    for role, node in got["nodes"].items():  # the plant: from its last tick to its exit
        assert node["last_tick_to_exit_s"] <= 2.0, (role, node["last_tick_to_exit_s"])
    assert got["codes"]["plant"] == 0 and got["codes"]["ecu"] == 0, consoles
    assert got["codes"]["tcu"] in (0, 1), consoles  # ended by itself (exit 1 if it lost the end)
