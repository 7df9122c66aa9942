"""The attacks of the authentication issue, against a lockstep run of three node processes with
SecOC on: an attacker on the same host-local bus (a thread of this process with a bus of its
own) builds frames with cantools from the DBC and the public E2E CRC, as anyone on the bus can.

Two runs: "forged" is the table's first three rows at once (a forged TCU_ClutchCmd, 10 mm, and a
forged TCU_EngineTorqueReq, override -100 Nm, each right after the real TCU's frame with its
alive counter one ahead: the plant sees the one, the ECU the other); "flood_and_replay" its last
two (both forged at 1 kHz with the attacker's own counter, and TCU_ClutchCmd frames replayed at
100 Hz from a recorded earlier run and from this run, 5 steps late).

Each attack: no forged or replayed frame is accepted (each is rejected once, as ``mac`` or
``freshness``), the real sender is never rejected, the launch locks up without a stall and its
engagement time is within 0.1 s of the unattacked run (`hil sim`: the same frames as lockstep).
"""

from __future__ import annotations

import json
import os
import random
import re
import threading
import time
from collections import Counter
from pathlib import Path

import can
import cantools
import pytest
from e2e.p01 import e2e_p01_protect

from hil.analysis.auth_verdicts import VERDICTS_FILE
from hil.analysis.decode import iter_frames
from hil.cli import main
from hil.protocol import default_dbc_path
from hil.protocol.secoc import derive_keys
from hil.run.keys import run_auth
from hil.run.processes import run_processes
from hil.run.sim import simulate
from hil.scenario.load import load_scenario
from hil.transport.spec import open_bus

pytestmark = pytest.mark.slow

SCENARIO = "launch_flat"
OVERRIDES = ["run.duration_s=4.5"]
SEED = 1
LAST_ATTACKED_STEP = 440  # of the 450 steps of 4.5 s (launch at 2.0 s, lock-up at about 3.4 s)
CMD, REQ, TICK = 0x100, 0x101, 0x080
ROLES = ("ecu", "tcu", "plant")
DB = cantools.database.load_file(str(default_dbc_path()))


def _forged(frame_id: int, signals: dict, counter: int, rng: random.Random) -> can.Message:
    """A frame as an attacker builds it: cantools, the public CRC, a guessed MAC."""
    message = DB.get_message_by_frame_id(frame_id)
    values = {s.name: 0 for s in message.signals} | signals
    values.update(AliveCounter=counter % 15, Mac=rng.getrandbits(24))
    data = bytearray(message.encode(values, strict=False))
    e2e_p01_protect(data, frame_id, increment_counter=False)
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


CLUTCH_10MM = {"TcuState": 1, "ThrowoutPosCmd": 10.0}
TORQUE_MINUS_100 = {"RequestMode": 1, "TorqueRequest": -100.0}


def _step(tick: can.Message) -> int:
    return int.from_bytes(tick.data[4:8], "little")  # HIL_Tick.StepIndex (32|32)


class Attacker(threading.Thread):
    """Listens to the run's bus and attacks once the first tick is out (after the run's listen)."""

    def __init__(self, spec, mode: str, recorded: list[can.Message]) -> None:
        super().__init__(daemon=True)
        self.bus = open_bus(spec)
        self.mode = mode
        self.recorded = recorded
        self.sent: Counter[int] = Counter()
        self.replayed: Counter[str] = Counter()
        self.stop = threading.Event()
        self.rng = random.Random(7)
        self._own = 0
        self._seen: list[can.Message] = []
        self._mine: Counter[bytes] = Counter()  # own frames come back (the multicast loop)
        self._attacking = False

    def send(self, msg: can.Message) -> None:
        self._mine[bytes(msg.data)] += 1
        self.bus.send(msg)
        self.sent[msg.arbitration_id] += 1

    def run(self) -> None:
        deadline = time.monotonic() + 120
        next_flood = 0.0
        try:
            while not self.stop.is_set() and time.monotonic() < deadline:
                msg = self.bus.recv(0.0005 if self.mode in ("flood", "replay") else 0.05)
                if msg is not None:
                    if msg.arbitration_id == TICK and msg.data[1] >> 4 & 3 == 1:
                        return  # RunState finished: the run is over
                    if msg.arbitration_id == TICK and _step(msg) >= LAST_ATTACKED_STEP:
                        return  # every frame sent reaches the nodes while they still listen
                    self._attacking |= msg.arbitration_id == TICK
                    if self._attacking:
                        self.react(msg)
                if self._attacking and time.monotonic() >= next_flood:
                    next_flood = time.monotonic() + 0.001
                    self.timed()
        finally:
            self.bus.shutdown()

    def react(self, msg: can.Message) -> None:
        """Counter one ahead of the real sender's, right after its frame."""
        if msg.arbitration_id not in (CMD, REQ):
            return
        if self._mine[bytes(msg.data)] > 0:  # the echo of a frame of the attacker's
            self._mine[bytes(msg.data)] -= 1
            return
        counter = (msg.data[1] & 0x0F) + 1
        if msg.arbitration_id == CMD and self.mode == "forged":
            self.send(_forged(CMD, CLUTCH_10MM, counter, self.rng))
        if msg.arbitration_id == REQ and self.mode == "forged":
            self.send(_forged(REQ, TORQUE_MINUS_100, counter, self.rng))
        if self.mode == "flood_and_replay" and msg.arbitration_id == CMD:
            self._seen.append(msg)  # this run's own frames, replayed 5 steps later

    def timed(self) -> None:
        """Every 1 ms: the flood with the attacker's own counter; the replays at 100 Hz."""
        if self.mode != "flood_and_replay":
            return
        self._own += 1
        self.send(_forged(CMD, CLUTCH_10MM, self._own, self.rng))
        self.send(_forged(REQ, TORQUE_MINUS_100, self._own, self.rng))
        if self._own % 10 == 0:
            if self.recorded:  # a recorded earlier run's TCU_ClutchCmd
                old = self.recorded.pop(0)
                self.send(can.Message(arbitration_id=CMD, data=old.data, is_extended_id=False))
                self.replayed["earlier run"] += 1
            if len(self._seen) > 5:  # this run's, 5 steps old
                old = self._seen.pop(0)
                self.send(can.Message(arbitration_id=CMD, data=old.data, is_extended_id=False))
                self.replayed["this run"] += 1


def _secrets(key: Path) -> list[bytes]:
    """The master key of a key file and the sender keys derived from it: hex, and raw."""
    master = bytes.fromhex(key.read_text())
    keys = [master, *derive_keys(master).values()]
    return [k.hex().encode() for k in keys] + [k.hex().upper().encode() for k in keys] + keys


class ProcScanner(threading.Thread):
    """Reads the command line and environment of the run's `hil node` processes (those on its
    bus port) while the run lasts."""

    def __init__(self, secrets: list[bytes], spec) -> None:
        super().__init__(daemon=True)
        self.secrets = secrets
        self.marker = next(a for a in spec.to_cli_args() if a.startswith("port=")).encode()
        self.stop = threading.Event()
        self.nodes: set[str] = set()
        self.hits: list[tuple[str, bytes]] = []

    @property
    def nodes_seen(self) -> int:
        return len(self.nodes)

    def run(self) -> None:
        deadline = time.monotonic() + 120
        while not self.stop.is_set() and time.monotonic() < deadline:
            for pid in (p for p in os.listdir("/proc") if p.isdigit()):
                try:
                    cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
                    if b"hil\0node" not in cmdline or self.marker not in cmdline:
                        continue  # not a node of this run: not read further
                    environ = Path(f"/proc/{pid}/environ").read_bytes()
                except OSError:
                    continue
                self.nodes.add(pid)
                for text in (cmdline, environ):
                    self.hits += [(pid, s) for s in self.secrets if s in text]
            self.stop.wait(0.05)


@pytest.fixture(scope="module")
def key(tmp_path_factory) -> Path:
    """The key file of every run here: the replayed frames come from an earlier run with the
    same --key-file (another epoch), the hardest replay to tell apart."""
    return _key_file(tmp_path_factory.mktemp("key"))


@pytest.fixture(scope="module")
def unattacked(tmp_path_factory, key) -> tuple[float, list[can.Message]]:
    """The unattacked run's engagement time (hil sim: the frames of lockstep) and its
    TCU_ClutchCmd frames, recorded for the replay (the same key file as the attacked runs)."""
    from hil.analysis.report import write_report

    folder = tmp_path_factory.mktemp("unattacked")
    simulate(load_scenario(SCENARIO, OVERRIDES), folder, seed=SEED, auth=run_auth(key_file=key))
    metrics = write_report(folder)
    recorded = [m for _, m in iter_frames(folder / "bus.log") if m.arbitration_id == CMD]
    return metrics["launches"][0]["engagement_time_s"], recorded


def _key_file(tmp_path: Path) -> Path:
    path = tmp_path / "master.key"
    path.write_text(os.urandom(16).hex() + "\n")
    path.chmod(0o600)
    return path


@pytest.mark.parametrize("mode", ["forged", "flood_and_replay"])
def test_an_attack_on_the_bus_changes_nothing(mode, unattacked, key, udp_spec, tmp_path) -> None:
    from hil.analysis.report import write_report

    reference_s, recorded = unattacked
    attacker = Attacker(udp_spec, mode, list(recorded[200:]))  # from the launch request on
    run_dir = tmp_path / "run"
    secrets = _secrets(key)
    scanner = ProcScanner(secrets, udp_spec)
    attacker.start()
    scanner.start()
    try:
        run_processes(
            SCENARIO,
            OVERRIDES,
            udp_spec,
            run_dir,
            clock="lockstep",
            seed=SEED,
            out=None,
            auth=run_auth(key_file=key),
        )
    finally:
        attacker.stop.set()
        scanner.stop.set()
        attacker.join(10)
        scanner.join(10)
    # The keys were never on a command line or in an environment, nor in the run folder.
    assert scanner.nodes_seen >= 3 and scanner.hits == [], (scanner.nodes_seen, scanner.hits)
    for path in run_dir.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert not any(s in data for s in secrets), path
    forged_cmd, forged_req = attacker.sent[CMD], attacker.sent[REQ]
    assert forged_cmd + forged_req > 100, attacker.sent
    # Each forged or replayed frame rejected once, by MAC or freshness; nothing else rejected.
    for role, forged in (("plant", forged_cmd), ("ecu", forged_req)):
        stats = json.loads((run_dir / "nodes" / f"{role}.json").read_text())
        rejected = stats["rx_rejected"]
        assert set(rejected) <= {"mac", "freshness"}, (role, rejected)
        assert forged - 3 <= sum(rejected.values()) <= forged, (role, rejected, forged)
        assert stats["rx_lost"] == 0, (role, stats["rx_lost"])  # the real sender: every frame
        if mode == "flood_and_replay" and role == "plant":
            # an earlier run's frames (same key file, another epoch) fail the MAC; this run's
            # are used up (freshness); the flood fails the MAC
            earlier, now = attacker.replayed["earlier run"], attacker.replayed["this run"]
            assert earlier > 20 and now > 20, attacker.replayed
            assert 0 < rejected.get("freshness", 0) <= now, (rejected, attacker.replayed)
            assert rejected.get("mac", 0) >= earlier, (rejected, attacker.replayed)
    # Zero forged or replayed frames accepted: each node took exactly the real senders' frames
    # (lockstep: every frame of every step), the plant TCU_ClutchCmd, ECU_EngineStatus and
    # HIL_LogAck, the ECU HIL_Tick (and the final one), TCU_EngineTorqueReq, DRIVER_Input and
    # PLANT_Crank.
    steps_of = {r: json.loads((run_dir / "nodes" / f"{r}.json").read_text()) for r in ROLES}
    n = {r: s["steps"] for r, s in steps_of.items()}
    assert steps_of["plant"]["rx_accepted"] == n["tcu"] + n["ecu"] + n["plant"], n
    assert steps_of["ecu"]["rx_accepted"] == n["plant"] + 1 + n["tcu"] + 2 * n["plant"], n
    # The recorder's verdicts: every real command authentic, every forged one not.
    verdicts = (run_dir / VERDICTS_FILE).read_text().splitlines()
    frames = [m for _, m in iter_frames(run_dir / "bus.log")]
    by_id = Counter((m.arbitration_id, v) for m, v in zip(frames, verdicts, strict=True))
    steps = json.loads((run_dir / "nodes" / "tcu.json").read_text())["steps"]
    assert by_id[(CMD, "authentic")] == by_id[(REQ, "authentic")] == steps
    logged = by_id[(CMD, "failed MAC")] + by_id[(CMD, "stale")]
    assert forged_cmd - 3 <= logged <= forged_cmd, (by_id, forged_cmd)
    # The launch as unattacked.
    metrics = write_report(run_dir)
    launch = metrics["launches"][0]
    assert metrics["stalled"] is False and metrics["lockup_reached"] is True
    assert abs(launch["engagement_time_s"] - reference_s) <= 0.1, (launch, reference_s)
    assert metrics["torque_request_bound_violations"] == 0  # no -100 Nm among the figures
    if mode == "forged":  # hil decode with the key counts the forged frames as MAC failures
        _decode_counts_the_forgeries(run_dir / "bus.log", key, forged_cmd + forged_req)


def _decode_counts_the_forgeries(log: Path, key: Path, forged: int) -> None:
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["decode", str(log), "--key-file", str(key)])
    summary = err.getvalue().splitlines()[-1]
    failed = re.search(r"(\d+) failed MAC", summary)
    assert code == 1 and failed and forged - 6 <= int(failed.group(1)) <= forged, summary
    assert "authentic" in summary and "stale" not in summary, summary
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        main(["decode", str(log)])
    assert "MACs not verified" in err.getvalue().splitlines()[-1]
