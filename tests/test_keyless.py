"""No keyless frame matters (the attack issue's table, run again over the host-local bus
against a running rig): forged rig inputs, recorder acknowledgements and ticks are rejected by
MAC, counted, and the run exits 0 with the unattacked run's figures and a complete log; an old
run's log replayed to a lone bench follower is accepted in nothing; a killed run's folder is
reported incomplete and its nodes end at once; of two rigs on one bus the later yields.

Runs of 2 s where no full launch is needed (tests/test_attacks.py has the full launches).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import can
import pytest
from test_attacks import TICK, _forged, _key_file, _step

from hil.analysis.auth_verdicts import VERDICTS_FILE
from hil.analysis.decode import iter_frames
from hil.analysis.report import write_report
from hil.cli import main
from hil.run.keys import run_auth
from hil.run.processes import run_processes
from hil.run.sim import simulate
from hil.scenario.load import load_scenario
from hil.transport.spec import open_bus

pytestmark = pytest.mark.slow

SHORT = ["run.duration_s=2"]
TIMEOUT_S = 120
VEHICLE, CRANK, LOG_ACK = 0x201, 0x202, 0x7F1
# what the attacker sends at which step of the run (after the plant's first tick)
PLAN = {
    40: ("HIL_Tick", {"RunState": 0}),  # the run's next step, ahead of the plant
    45: ("PLANT_Vehicle", {"VehicleSpeed": 20.0, "RoadSlope": 0.3}),
    50: ("PLANT_Crank", {"CrankSpeed": 500.0}),
    **{k: ("HIL_LogAck", {"StepIndex": 0xFFFFFFFF}) for k in range(55, 63)},
    70: ("HIL_Tick", {"RunState": 1}),  # a forged end of the run
}
TIMING = ("_us", "run_s", "cpu_s", "wall", "node_phases", "authentication", "frames_logged")
TIMING += ("frames_rejected", "intruders", "nodes", "run_complete")  # hil run's status


def _flat(d, p=""):
    if isinstance(d, dict):
        return {k2: v for k, x in d.items() for k2, v in _flat(x, f"{p}.{k}").items()}
    if isinstance(d, list):
        return {k2: v for i, x in enumerate(d) for k2, v in _flat(x, f"{p}[{i}]").items()}
    return {p: d}


class Forger(threading.Thread):
    """Sends `PLAN`'s forged frames, each right after the real tick of its step."""

    def __init__(self, spec) -> None:
        super().__init__(daemon=True)
        self.bus = open_bus(spec)
        self.sent: Counter[str] = Counter()
        self.stop = threading.Event()
        self._last: dict[int, can.Message] = {}

    def run(self) -> None:
        deadline = time.monotonic() + TIMEOUT_S
        try:
            while not self.stop.is_set() and time.monotonic() < deadline:
                msg = self.bus.recv(0.05)
                if msg is None:
                    continue
                self._last[msg.arbitration_id] = msg
                if msg.arbitration_id == TICK and _step(msg) in PLAN:
                    self._forge(msg)
        finally:
            self.bus.shutdown()

    def _forge(self, tick: can.Message) -> None:
        name, signals = PLAN[_step(tick)]
        if name == "HIL_Tick":
            run_id = int.from_bytes(tick.data[2:4], "little")
            signals = {**signals, "RunId": run_id, "StepIndex": _step(tick) + 1}
            ref = tick
        else:
            ref = self._last.get({"PLANT_Vehicle": VEHICLE, "PLANT_Crank": CRANK}.get(name, 0))
        counter = (ref.data[1] & 0x0F) + 1 if ref is not None else self.sent[name]
        frame_id = {"HIL_Tick": TICK, "PLANT_Vehicle": VEHICLE, "PLANT_Crank": CRANK}
        self.bus.send(_forged(frame_id.get(name, LOG_ACK), signals, counter, _Rng()))
        self.sent[name] += 1


class _Rng:
    """A guessed MAC: any number does (`_forged` draws it)."""

    @staticmethod
    def getrandbits(bits: int) -> int:
        return 0x5A5A5A & ((1 << bits) - 1)


def _run(spec, run_dir: Path, key: Path) -> dict:
    """A lockstep `hil run` of 2 s (it raises unless every node ends well) and its report."""
    run_processes(
        "launch_flat", SHORT, spec, run_dir, clock="lockstep", seed=1, out=None,
        auth=run_auth(key_file=key),
    )  # fmt: skip
    return write_report(run_dir, figures=False)


def test_forged_ticks_inputs_and_acks_are_counted_and_change_nothing(udp_spec, tmp_path) -> None:
    key = _key_file(tmp_path)
    unattacked = tmp_path / "unattacked"  # hil sim: the same frames as lockstep
    simulate(load_scenario("launch_flat", SHORT), unattacked, seed=1, auth=run_auth(key_file=key))
    reference = _flat(write_report(unattacked, figures=False))
    forger = Forger(udp_spec)
    forger.start()
    run_dir = tmp_path / "attacked"
    try:
        metrics = _run(udp_spec, run_dir, key)  # exit 0: run_processes raises otherwise
    finally:
        forger.stop.set()
        forger.join(10)
    assert forger.sent == {"HIL_Tick": 2, "PLANT_Vehicle": 1, "PLANT_Crank": 1, "HIL_LogAck": 8}
    assert metrics["log_complete"] is True and metrics["run_ended"] is True
    # the unattacked run's figures (another epoch: only the timing differs)
    got = _flat(metrics)
    differ = [k for k in set(got) | set(reference) if got.get(k) != reference.get(k)]
    assert [k for k in differ if not any(t in k for t in TIMING)] == []
    # every forged frame logged and judged: failed MAC
    verdicts = (run_dir / VERDICTS_FILE).read_text().splitlines()
    frames = [m for _, m in iter_frames(run_dir / "bus.log")]
    by = Counter((m.arbitration_id, v) for m, v in zip(frames, verdicts, strict=True))
    assert by[(TICK, "failed MAC")] == 2 and by[(LOG_ACK, "failed MAC")] == 8, by
    assert by[(VEHICLE, "failed MAC")] == 1 and by[(CRANK, "failed MAC")] == 1, by
    nodes = {r: json.loads((run_dir / "nodes" / f"{r}.json").read_text()) for r in ("ecu", "tcu")}
    plant = json.loads((run_dir / "nodes" / "plant.json").read_text())
    assert sum(plant["intruders"]["0x080 HIL_Tick"].values()) == 2  # counted, not the end
    assert sum(plant["rx_rejected"].values()) >= 8, plant["rx_rejected"]  # the acks
    assert nodes["tcu"]["rx_rejected"] and nodes["ecu"]["rx_rejected"]


def test_an_old_log_replayed_to_a_lone_bench_follower_gives_it_nothing(udp_spec, tmp_path) -> None:
    """A TCU started alone with the key file hears an earlier run's whole log (same key file)
    before the real plant comes: it accepts none of it and steps on nothing, then joins the
    real plant (its challenge answered) and runs the launch with it."""
    key = _key_file(tmp_path)
    old = tmp_path / "old"
    simulate(load_scenario("launch_flat", ["run.duration_s=3"]), old, auth=run_auth(key_file=key))
    base = [sys.executable, "-m", "hil", "node"]
    opts = [*udp_spec.to_cli_args(), "--clock", "lockstep", "--key-file", str(key)]
    opts += ["--set", "run.duration_s=1.5"]

    def node(role: str) -> subprocess.Popen[bytes]:
        out = open(tmp_path / f"{role}.txt", "wb")  # noqa: SIM115  (closed with the process)
        cmd = [*base, role, *opts, "--stats", str(tmp_path / f"{role}.json")]
        cmd += ["--ready-file", str(tmp_path / f"{role}.ready")]
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)

    procs = [node("tcu")]
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while not (tmp_path / "tcu.ready").exists():  # it listens: the replay reaches it
            assert procs[0].poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        bus = open_bus(udp_spec)
        try:
            for i, (_, msg) in enumerate(iter_frames(old / "bus.log")):
                bus.send(
                    can.Message(
                        arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False
                    )
                )
                if i % 50 == 0:
                    time.sleep(0.005)  # within the receive buffer
        finally:
            bus.shutdown()
        time.sleep(0.5)
        assert procs[0].poll() is None, (tmp_path / "tcu.txt").read_text()
        procs += [node("ecu"), node("plant")]
        for proc in procs[::-1]:
            assert proc.wait(TIMEOUT_S) == 0, (tmp_path / "tcu.txt").read_text()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
    tcu, plant = (json.loads((tmp_path / f"{r}.json").read_text()) for r in ("tcu", "plant"))
    assert tcu["steps"] == plant["steps"] == 150
    # the real plant's and ECU's frames only: per step the tick and 4 inputs, the last tick;
    # the plant's 3 inputs of step 0 come before its first tick, when the step is not known yet
    assert 5 * plant["steps"] - 2 <= tcu["rx_accepted"] <= 5 * plant["steps"] + 1, tcu
    assert tcu["rx_rejected"]["unverifiable: no epoch yet"] > 1000, tcu["rx_rejected"]
    assert tcu["join"]["joined"] is True and plant["join"]["joined"] == ["ECU", "TCU"]


def test_a_killed_run_s_nodes_end_and_its_folder_is_incomplete(udp_spec, tmp_path, capsys) -> None:
    run_dir = tmp_path / "killed"
    cmd = [sys.executable, "-m", "hil", "run", "--clock", "lockstep", "--no-figures"]
    cmd += ["--out", str(run_dir), *udp_spec.to_cli_args()]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = run_dir / "bus.log"
    deadline = time.monotonic() + TIMEOUT_S
    while not (log.exists() and log.stat().st_size > 100_000):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    killed = time.monotonic()
    marker = next(a for a in udp_spec.to_cli_args() if a.startswith("port=")).encode()
    while _nodes_of(marker):  # the parent-death signal: within 1 s (5x allowed here)
        assert time.monotonic() - killed < 5.0, _nodes_of(marker)
        time.sleep(0.02)
    assert main(["report", str(run_dir), "--no-figures"]) == 1
    assert "the run ended before its last step" in capsys.readouterr().err
    assert json.loads((run_dir / "metrics.json").read_text())["log_complete"] is False


def _nodes_of(marker: bytes) -> list[str]:
    """The live `hil node` processes of the run on that port."""
    found = []
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            state = Path(f"/proc/{pid}/stat").read_text().split()[2]
        except OSError:
            continue
        if b"hil\0node" in cmdline and marker in cmdline and state != "Z":
            found.append(pid)
    return found


def test_of_two_rigs_started_a_second_apart_the_later_yields(udp_spec, tmp_path) -> None:
    """The first in real time for a minute: it still runs when the second has yielded, and is
    then stopped (SIGTERM: every node stopped)."""

    def start(name: str, *extra: str) -> subprocess.Popen[str]:
        cmd = [sys.executable, "-m", "hil", "run", "--no-figures", *extra]
        cmd += ["--out", str(tmp_path / name), *udp_spec.to_cli_args()]
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    procs = [start("first", "--clock", "realtime", "--set", "run.duration_s=60")]
    try:
        time.sleep(1.0)
        procs.append(start("second", "--clock", "lockstep", "--set", SHORT[0]))
        _, err = procs[1].communicate(timeout=TIMEOUT_S)
        assert procs[1].returncode == 1, err
        # the parent's listen or, if the first had not ticked yet then, the plant's own
        assert "this one yields" in err or "already carries another rig's traffic" in err, err
        assert procs[0].poll() is None, procs[0].communicate()  # the earlier one runs on
        procs[0].terminate()
        _, err = procs[0].communicate(timeout=TIMEOUT_S)
        assert procs[0].returncode == 130 and "interrupted" in err, err  # the SIGTERM
        assert "another rig" not in err and "yields" not in err, err
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
