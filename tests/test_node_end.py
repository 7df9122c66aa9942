"""Nodes end on their own (the bench issue, item 2), as `hil node` processes on the host-local
bus with a key file: a realtime follower ends after the last authentic tick of the run it
joined (exit 0 with the end-of-run tick, non-zero naming the reason without it), and a lockstep
plant whose follower stops answering fails naming it. The seconds from the last tick to the
exit are in ``nodes/<role>.json`` (``last_tick_to_exit_s``); limits here allow 5x the nominal."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

TIMEOUT_S = 120


def _node(role: str, spec, tmp_path: Path, clock: str, *extra: str) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "hil", "node", role, *spec.to_cli_args(), "--clock", clock]
    cmd += ["--key-file", str(_key_path(tmp_path)), "--stats", str(tmp_path / f"{role}.json")]
    cmd += ["--ready-file", str(tmp_path / f"{role}.ready"), *extra]
    out = open(tmp_path / f"{role}.txt", "wb")  # noqa: SIM115  (closed with the process)
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)


def _key_path(tmp_path: Path) -> Path:
    """The nodes' key file (made by the first)."""
    path = tmp_path / "master.key"
    if not path.exists():
        path.write_text(os.urandom(16).hex() + "\n")
        path.chmod(0o600)
    return path


def _ready(tmp_path: Path, procs: dict[str, subprocess.Popen[bytes]]) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    for role, proc in procs.items():
        while not (tmp_path / f"{role}.ready").exists():
            assert proc.poll() is None, (tmp_path / f"{role}.txt").read_text()
            assert time.monotonic() < deadline
            time.sleep(0.02)


def _stats(tmp_path: Path, role: str) -> dict:
    return json.loads((tmp_path / f"{role}.json").read_text())


def _end(procs) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


@pytest.mark.parametrize("plant_end", ["end_of_run_tick", "killed"])
def test_a_realtime_follower_ends_after_the_last_tick(udp_spec, tmp_path, plant_end) -> None:
    followers = {r: _node(r, udp_spec, tmp_path, "realtime") for r in ("ecu", "tcu")}
    procs = list(followers.values())
    try:
        _ready(tmp_path, followers)
        plant = _node("plant", udp_spec, tmp_path, "realtime", "--set", "run.duration_s=1.5")
        procs.append(plant)
        if plant_end == "killed":
            deadline = time.monotonic() + TIMEOUT_S
            while not (tmp_path / "tcu.txt").read_text().count("run id"):  # joined, ticking
                assert time.monotonic() < deadline and plant.poll() is None
                time.sleep(0.02)
            time.sleep(0.5)
            plant.kill()
        else:
            assert plant.wait(TIMEOUT_S) == 0, (tmp_path / "plant.txt").read_text()
        codes = {r: p.wait(TIMEOUT_S) for r, p in followers.items()}
    finally:
        _end(procs)
    for role, code in codes.items():
        stats, console = _stats(tmp_path, role), (tmp_path / f"{role}.txt").read_text()
        if plant_end == "killed":  # non-zero, and why
            assert code == 1 and "no end-of-run tick" in console, console
            assert 1.0 <= stats["last_tick_to_exit_s"] <= 5.0, stats  # 1 s nominal
        else:
            assert code == 0, console
            assert stats["last_tick_to_exit_s"] <= 2.0, stats  # within 2 s of the plant's end


def test_a_lockstep_plant_fails_naming_the_follower_that_stopped(udp_spec, tmp_path) -> None:
    ecu = _node("ecu", udp_spec, tmp_path, "lockstep")
    procs = [ecu]
    try:
        _ready(tmp_path, {"ecu": ecu})
        start = time.monotonic()
        plant = _node("plant", udp_spec, tmp_path, "lockstep", "--follower-timeout", "1")
        procs.append(plant)
        assert plant.wait(TIMEOUT_S) == 1
        took = time.monotonic() - start
    finally:
        _end(procs)
    console = (tmp_path / "plant.txt").read_text()
    assert "no TCU_ClutchCmd from TCU for 1 s" in console and "TCU stopped answering" in console
    assert "Traceback" not in console
    # its start-up, the wait for the TCU's join (the follower timeout, 1 s), then the 1 s
    # limit: nowhere near the 2 s per step of a plant that steps on without it
    assert took < 5 * (1.0 + 1.0) + 30, took
