"""A restarted TCU process is taken back without restarting the others: three `hil node`
processes in lockstep on the host-local bus with one key file (the plant advances after 0.2 s
without a reply); the TCU dies mid-run and a new
TCU process (new counters, the epoch from the plant's next authentic tick) takes its place.
Its first frames fail only the alive counter; after the receive timeout the plant and the ECU
follow it again. No MAC or freshness rejection of a real sender, anywhere."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

OVERRIDES = ["--set", "run.duration_s=4.5"]


def _node(role: str, spec, key: Path, folder: Path, *extra: str) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "hil", "node", role, "launch_flat", *spec.to_cli_args()]
    cmd += ["--clock", "lockstep", "--key-file", str(key), *OVERRIDES, *extra]
    cmd += ["--stats", str(folder / f"{role}.json"), "--ready-file", str(folder / f"{role}.ready")]
    console = open(folder / f"{role}.txt", "ab")  # noqa: SIM115  (closed with the process)
    return subprocess.Popen(cmd, stdout=console, stderr=subprocess.STDOUT)


def _wait(path: Path, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert proc.poll() is None, f"{path.stem} exited with {proc.returncode}"
        assert time.monotonic() < deadline, f"no {path}"
        time.sleep(0.02)


def test_a_restarted_tcu_process_is_taken_back(udp_spec, tmp_path) -> None:
    key = tmp_path / "master.key"
    key.write_text(os.urandom(16).hex() + "\n")
    key.chmod(0o600)
    procs: list[subprocess.Popen[bytes]] = []
    try:
        ecu = _node("ecu", udp_spec, key, tmp_path)
        tcu = _node("tcu", udp_spec, key, tmp_path, "--die-at-step", "300")
        go = ["--start-file", str(tmp_path / "go"), "--reply-timeout", "0.2"]
        go += ["--follower-timeout", "120"]  # the plant steps on while the TCU is restarted
        plant = _node("plant", udp_spec, key, tmp_path, *go)
        procs += [ecu, tcu, plant]
        for role, proc in (("ecu", ecu), ("tcu", tcu), ("plant", plant)):
            _wait(tmp_path / f"{role}.ready", proc)
        (tmp_path / "go").write_text("")
        assert tcu.wait(30) == 3  # died on purpose (--die-at-step)
        first = json.loads((tmp_path / "tcu.json").read_text())
        (tmp_path / "tcu.ready").unlink()
        tcu2 = _node("tcu", udp_spec, key, tmp_path)
        procs.append(tcu2)
        assert plant.wait(60) == 0, (tmp_path / "plant.txt").read_text()
        assert tcu2.wait(30) == 0 and ecu.wait(30) == 0
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
    assert first["steps"] == 301  # steps 0..300 (1 s into the launch), then it dies
    second = json.loads((tmp_path / "tcu.json").read_text())
    # before its first authentic tick the new TCU knows no epoch: it cannot judge, and sends nothing
    assert second["steps"] > 50, second
    assert set(second["rx_rejected"]) <= {"unverifiable: no epoch yet"}, second["rx_rejected"]
    assert second["steps"] + first["steps"] < 450  # the plant went on without it meanwhile
    for role, message in (("plant", "TCU_ClutchCmd"), ("ecu", "TCU_EngineTorqueReq")):
        stats = json.loads((tmp_path / f"{role}.json").read_text())
        rejected = stats["rx_rejected"]
        assert "mac" not in rejected and "freshness" not in rejected, (role, rejected)
        events = [(e["event"], e["message"]) for e in stats["events"]]
        assert ("timeout", message) in events and ("recovered", message) in events, events
        assert events.index(("timeout", message)) < events.index(("recovered", message))
