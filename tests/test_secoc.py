"""SecOC in the protocol layer: framing, freshness, keys; a receiver changes no state on a frame
that fails E2E or the MAC (`hil.protocol.secoc`, docs/architecture.md "Authentication")."""

from __future__ import annotations

import json
import os

import can
import pytest
from e2e.p01 import e2e_p01_protect

from firmware_sim.values import TcuState, TorqueRequestMode
from hil.cli import main
from hil.protocol import Protocol, Receiver, Sender
from hil.protocol.messages import DriverInput, HilTick, TcuClutchCmd, TcuEngineTorqueReq
from hil.protocol.secoc import (
    WINDOW,
    AuthConfig,
    KeyFileError,
    derive_keys,
    read_key_file,
)
from hil.protocol.values import RunState
from hil.run.keys import RunAuth, keys_for, read_key_line, run_auth
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

PROTOCOL = Protocol()
MASTER = bytes(range(16))
EPOCH = 0x5EC0C
CMD = TcuClutchCmd(TcuState.LAUNCH, 4.2)


def _pair(epoch: int | None = EPOCH, master: bytes = MASTER):
    """The TCU's sender and the plant's receiver of one run."""
    config = AuthConfig.from_master(master, epoch)
    tcu, plant = config.session(), config.session()
    return Sender(PROTOCOL, tcu), tcu, Receiver(PROTOCOL, ["TCU_ClutchCmd"], session=plant), plant


def _at(session, step: int) -> None:
    session.step = step


def test_the_layout_is_the_dbc_s() -> None:
    secured = PROTOCOL.secured
    assert set(secured) == {
        "HIL_Tick",
        "ECU_EngineStatus",
        "TCU_ClutchCmd",
        "TCU_EngineTorqueReq",
        "PLANT_Driveline",
        "PLANT_Vehicle",
        "PLANT_Crank",
        "DRIVER_Input",
        "HIL_LogAck",
    }
    assert secured["TCU_ClutchCmd"].in_frame and secured["TCU_EngineTorqueReq"].in_frame
    assert secured["ECU_EngineStatus"].crypto_name == "ECU_EngineStatusAuth"
    assert secured["PLANT_Crank"].in_frame  # DLC 8 since 1.8: room for its freshness and MAC
    assert secured["PLANT_Vehicle"].crypto_name == "PLANT_VehicleAuth"
    assert secured["HIL_LogAck"].sender == "LOGGER"  # the recorder's own key
    assert secured["HIL_Tick"].epoch_shift == 8
    # unauthenticated: the logger-only messages (no node acts on them)
    assert "TCU_ControlStatus" not in secured and "HIL_Truth" not in secured
    assert PROTOCOL.version == "clutch-hil 1.9"


def test_in_frame_mac_and_freshness_round_trip_and_the_crc_is_last() -> None:
    sender, tcu, receiver, plant = _pair()
    frames = []
    for k in range(3):
        _at(tcu, k)
        _at(plant, k)
        (frame,) = sender.frames(CMD)
        frames.append(frame)
        assert frame.data[4] == (k * 4) & 0xFF  # the low 8 bits of step * 4
        assert receiver.accept(frame).message == CMD, receiver.last_error
    data = bytearray(frames[-1].data)
    check = bytearray(data)
    e2e_p01_protect(check, 0x100, increment_counter=False)  # the CRC covers the MAC bytes
    assert check == data
    # cantools users see both as signals; the typed value has neither
    decoded = PROTOCOL.database.decode_message(0x100, bytes(data))
    assert {"Freshness", "Mac"} <= set(decoded)
    assert PROTOCOL.decode(0x100, bytes(data)).signals == {"TcuState": 1, "ThrowoutPosCmd": 4.2}


def _forged(frame: can.Message, **change) -> can.Message:
    """A frame with a changed byte and a valid CRC: what anyone on the bus can build."""
    data = bytearray(frame.data)
    for index, value in change.get("bytes", {}).items():
        data[index] = value
    e2e_p01_protect(data, frame.arbitration_id, increment_counter=False)
    return can.Message(arbitration_id=frame.arbitration_id, data=data, is_extended_id=False)


def test_a_forged_frame_with_the_counter_one_ahead_changes_no_state() -> None:
    """The lock-out of the issue: the forged frame moved the counter state on; now it fails
    the MAC, changes nothing, and the real sender's next frame is accepted."""
    sender, tcu, receiver, plant = _pair()
    (real,) = sender.frames(CMD)
    assert receiver.accept(real) is not None
    (next_real,) = sender.frames(CMD)
    ahead = (next_real.data[1] & 0xF0) | ((next_real.data[1] & 0x0F) % 15)
    forged = _forged(next_real, bytes={1: ahead, 2: 0x10, 3: 0x27})  # 10 mm, counter one ahead
    assert receiver.accept(forged) is None and receiver.last_error.reason.value == "mac"
    assert receiver.accept(next_real) is not None, receiver.last_error
    assert dict(receiver.stats.rejected) == {"mac": 1} and receiver.stats.lost == 0


def test_replays_are_stale_and_two_sends_in_one_tick_pass() -> None:
    sender, tcu, receiver, plant = _pair()
    sent = []
    for k in range(20):
        _at(tcu, k)
        _at(plant, k)
        for _ in range(2):  # twice in one tick: the sub-counter
            (frame,) = sender.frames(CMD)
            sent.append(frame)
            assert receiver.accept(frame) is not None, receiver.last_error
    for old in (sent[-1], sent[-3], sent[5]):  # this run's frames again
        assert receiver.accept(old) is None
    assert dict(receiver.stats.rejected) == {"freshness": 3}  # MAC good, counter used up
    # the same frames, from an earlier run with the same key (another epoch): MAC fails
    other_sender, other, _, _ = _pair(epoch=EPOCH + 1)
    _at(other, 19)
    (earlier,) = other_sender.frames(CMD)
    assert receiver.accept(earlier) is None and receiver.last_error.reason.value == "mac"


def test_the_window_and_the_8_bit_wrap() -> None:
    sender, tcu, receiver, plant = _pair()
    for k in range(0, 200):  # the 8-bit value wraps every 64 steps
        _at(tcu, k)
        _at(plant, k)
        assert receiver.accept(sender.frames(CMD)[0]) is not None
    _at(tcu, 200 + WINDOW // 4 + 1)  # beyond the window while the latest is recent
    assert receiver.accept(sender.frames(CMD)[0]) is None
    assert receiver.last_error.reason.value in ("freshness", "mac")


def test_a_restarted_sender_is_taken_back() -> None:
    """A new TCU process (counters from zero) at step 300: its freshness counter starts at the
    current step, above all the old TCU sent; after the receive timeout the receiver takes it."""
    sender, tcu, receiver, plant = _pair()
    for k in range(100):
        _at(tcu, k)
        _at(plant, k)
        receiver.accept(sender.frames(CMD)[0])
    config = AuthConfig.from_master(MASTER, EPOCH)
    new_session = config.session()
    restarted = Sender(PROTOCOL, new_session)
    _at(new_session, 300)
    _at(plant, 300)
    first = restarted.frames(CMD)[0]
    assert receiver.accept(first) is None  # its alive counter restarts: a counter rejection
    assert receiver.last_error.reason.value == "alive counter out of sequence"
    receiver.resync("TCU_ClutchCmd")  # what the node does on the timeout
    _at(new_session, 301)
    _at(plant, 301)
    assert receiver.accept(restarted.frames(CMD)[0]) is not None, receiver.last_error
    assert "mac" not in receiver.stats.rejected and "freshness" not in receiver.stats.rejected


def test_a_collection_is_verified_together_and_a_forged_authentic_frame_waits_out() -> None:
    config = AuthConfig.from_master(MASTER, EPOCH)
    plant, tcu = config.session(), config.session()
    sender = Sender(PROTOCOL, plant)
    receiver = Receiver(PROTOCOL, PROTOCOL.received_by("TCU"), session=tcu)
    _at(plant, 0)
    tick, tick_auth = sender.frames(HilTick(0, RunState.RUNNING, 7))
    driver = DriverInput(True, 30.0, 0.0)
    authentic, crypto = sender.frames(driver)
    assert receiver.accept(tick) is None and receiver.accept(tick_auth).message.step_index == 0
    assert receiver.accept(authentic) is None  # waits for its crypto PDU
    forged = _forged(authentic, bytes={2: 0xE8, 3: 0x03})  # pedal 100 %
    assert receiver.accept(forged) is None  # waits too
    assert receiver.accept(crypto).message == driver
    # the forged one never gets a valid crypto PDU; a forged crypto PDU fails the MAC
    fake = bytearray(crypto.data)
    fake[0], fake[5] = forged.data[0], fake[5] ^ 1
    fake_pdu = can.Message(arbitration_id=crypto.arbitration_id, data=fake, is_extended_id=False)
    assert receiver.accept(fake_pdu) is None
    assert receiver.last_error.reason.value == "mac"
    assert receiver.stats.accepted == 2


def test_the_memo_gives_the_same_macs() -> None:
    memo: dict = {}
    a = Sender(PROTOCOL, AuthConfig.from_master(MASTER, EPOCH, memo).session())
    b = Sender(PROTOCOL, AuthConfig.from_master(MASTER, EPOCH).session())
    req = TcuEngineTorqueReq(TorqueRequestMode.OVERRIDE, 50.0)
    assert a.frames(req)[0].data == b.frames(req)[0].data and memo


def test_keys_per_sender_and_what_each_node_holds() -> None:
    keys = derive_keys(MASTER)
    assert set(keys) == {"ECU", "TCU", "PLANT", "LOGGER"}  # the recorder signs HIL_LogAck
    assert len({*keys.values()}) == 4 and all(len(k) == 16 for k in keys.values())
    assert derive_keys(MASTER) == keys and derive_keys(bytes(16)) != keys
    assert set(keys_for("ecu", PROTOCOL, keys)) == {"ECU", "TCU", "PLANT"}
    auth = RunAuth(keys, EPOCH, "test")
    import io

    line = auth.line_for("tcu", PROTOCOL)
    back = read_key_line(io.StringIO(line.decode()))
    assert back.epoch == EPOCH and dict(back.keys) == keys_for("tcu", PROTOCOL, keys)


def test_a_key_file_readable_by_others_is_refused(tmp_path, capsys) -> None:
    path = tmp_path / "master.key"
    path.write_text(MASTER.hex() + "\n")
    path.chmod(0o640)
    with pytest.raises(KeyFileError, match="accessible by others .*chmod 600"):
        read_key_file(path)
    assert main(["sim", "launch_flat", "--key-file", str(path), "--out", str(tmp_path / "x")]) == 2
    assert "chmod 600" in capsys.readouterr().err
    path.chmod(0o600)
    assert read_key_file(path) == MASTER
    path.write_text("not hex")
    with pytest.raises(KeyFileError, match="not hex"):
        read_key_file(path)
    assert run_auth(no_auth=True).provenance == "off (--no-auth)"


def test_no_auth_runs_e2e_only_and_the_report_says_so(tmp_path) -> None:
    """--no-auth: no MACs, no crypto PDUs (interoperates with a TCU without SecOC)."""
    from hil.analysis.report import write_report

    simulate(
        load_scenario("launch_flat", ["run.duration_s=2.0"]), tmp_path, auth=run_auth(no_auth=True)
    )
    metrics = write_report(tmp_path)
    # 13 messages per step and the recorder's HIL_LogAck, TCU_IdentStatus, TCU_LearnStatus and
    # TCU_VehicleStatus every 10th, the last tick
    assert metrics["frames_logged"] == 200 * 14 + 3 * 20 + 1 and metrics["frames_rejected"] == 0
    assert metrics["authentication"]["state"] == "off (--no-auth)"
    assert metrics["authentication"]["verified"] is False
    assert not (tmp_path / "bus.auth").exists()
    # a TCU without SecOC (zero MAC bytes) is taken by a plant with --no-auth only
    plain = Sender(PROTOCOL).frames(CMD)[0]
    assert Receiver(PROTOCOL, ["TCU_ClutchCmd"]).accept(plain) is not None
    _, _, secured, _ = _pair()
    assert secured.accept(plain) is None


def test_a_sim_s_verdicts_and_the_keys_never_in_the_run_folder(tmp_path) -> None:
    auth = RunAuth(derive_keys(MASTER), EPOCH, "test")
    simulate(load_scenario("launch_flat", ["run.duration_s=1.0"]), tmp_path, auth=auth)
    verdicts = (tmp_path / "bus.auth").read_text().splitlines()
    assert set(verdicts) == {"authentic", "not authenticated"}
    # 9 authenticated messages and 6 crypto PDUs per step (HIL_LogAck, the recorder's, too);
    # the last tick and its crypto PDU
    assert verdicts.count("authentic") == 100 * 15 + 2
    secrets = [k.hex() for k in auth.keys.values()] + [MASTER.hex()]
    for path in tmp_path.rglob("*"):
        if path.is_file():
            text = path.read_bytes()
            assert not any(s.encode() in text for s in secrets), path
    stats = json.loads((tmp_path / "nodes" / "plant.json").read_text())
    assert stats["rx_rejected"] == {}
    assert os.environ.get("CLUTCH_HIL_KEY") is None


def _bad_key_files(tmp_path):
    """(file, what the error says) for every kind of bad key file a user could give."""
    good = MASTER.hex() + "\n"
    cases = {
        "missing.key": (None, 0o600, "No such file"),
        "binary.key": (b"\xff\xfe" + os.urandom(16), 0o600, "not hex"),
        "prefixed.key": (("0x" + good).encode(), 0o600, "not hex"),
        "short.key": (MASTER.hex()[:30].encode(), 0o600, "30 hex digits, expected 32"),
        "long.key": ((MASTER.hex() * 2).encode(), 0o600, "64 hex digits, expected 32"),
        "empty.key": (b"", 0o600, "0 hex digits"),
        "group.key": (good.encode(), 0o640, "accessible by others .*chmod 600"),
        "world.key": (good.encode(), 0o604, "accessible by others"),
        "groupwrite.key": (good.encode(), 0o620, "accessible by others"),
    }
    for name, (content, mode, message) in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
            path.chmod(mode)
        yield path, message
    fifo = tmp_path / "fifo.key"
    os.mkfifo(fifo, 0o600)  # reading it would block: refused before
    yield fifo, "not a regular file"
    yield tmp_path, "not a regular file"


def test_every_bad_key_file_is_refused_naming_it(tmp_path, capsys) -> None:
    import re

    for path, message in _bad_key_files(tmp_path):
        with pytest.raises(KeyFileError, match=message):
            read_key_file(path)
        commands = (
            ["sim", "--out", str(tmp_path / "never")],
            ["run", "--out", str(tmp_path / "never")],
            ["node", "tcu"],
            ["decode", str(tmp_path / "no.log")],
        )
        for command in commands:
            assert main([*command, "--key-file", str(path)]) == 2, (command, path)
            err = capsys.readouterr().err
            assert str(path) in err and re.search(message, err), (command, err)
            assert "Traceback" not in err
    assert not (tmp_path / "never").exists()  # no run folder for a run that cannot start


def test_a_node_with_a_key_file_keeps_only_the_keys_it_needs(tmp_path) -> None:
    import io

    from hil.run.keys import node_auth

    path = tmp_path / "master.key"
    path.write_text(MASTER.hex())
    path.chmod(0o600)
    keys = derive_keys(MASTER)
    for role in ("ecu", "tcu", "plant"):
        config = node_auth(
            no_auth=False, key_file=str(path), key_stdin=False, stdin=io.StringIO(), role=role
        )
        assert dict(config.keys) == keys_for(role, PROTOCOL, keys) and config.epoch is None
        assert MASTER not in config.keys.values()
        line = RunAuth(keys, EPOCH, "test").line_for(role, PROTOCOL).decode()
        config = node_auth(
            no_auth=False, key_file=None, key_stdin=True, stdin=io.StringIO(line), role=role
        )
        assert dict(config.keys) == keys_for(role, PROTOCOL, keys) and config.epoch == EPOCH
    # a receiver holds no key of a sender it does not hear: a PLANT_-only listener
    assert set(keys_for("tcu", PROTOCOL, {"ECU": b"e" * 16, "X": b"x" * 16})) == {"ECU"}


def test_a_replayed_tick_of_an_earlier_run_with_the_same_key_changes_nothing() -> None:
    """An earlier run's HIL_Tick and HIL_TickAuth (same master key, another epoch) against a
    node of this run: rejected (freshness: not this run's epoch), its step not taken."""
    earlier = AuthConfig.from_master(MASTER, EPOCH + 1).session()
    now = AuthConfig.from_master(MASTER, EPOCH)
    plant, tcu = now.session(), now.session()
    receiver = Receiver(PROTOCOL, PROTOCOL.received_by("TCU"), session=tcu)
    real = Sender(PROTOCOL, plant)
    replay = Sender(PROTOCOL, earlier)
    for k in range(3):
        _at(plant, k)
        for frame in real.frames(HilTick(k, RunState.RUNNING, 7)):
            decoded = receiver.accept(frame)
        assert decoded is not None and decoded.message.step_index == k, receiver.last_error
    _at(earlier, 50)
    tick, auth = replay.frames(HilTick(50, RunState.RUNNING, 7))
    assert receiver.accept(tick) is None and receiver.accept(auth) is None
    assert receiver.last_error.reason.value == "freshness"
    assert tcu.epoch == EPOCH
    _at(plant, 3)
    frames = real.frames(HilTick(3, RunState.RUNNING, 7))
    assert receiver.accept(frames[0]) is None and receiver.accept(frames[1]) is not None
    assert receiver.stats.rejected["freshness"] == 1


def test_a_burst_of_forged_frames_before_the_crypto_pdu_does_not_push_the_real_one_out() -> None:
    """On CAN a forged DRIVER_Input (0x300) wins the arbitration against the real one's crypto
    PDU (0x301): a burst of them between the two must not make the real frame fail."""
    from hil.protocol.receiver import PENDING_LIMIT

    config = AuthConfig.from_master(MASTER, EPOCH)
    plant, tcu = config.session(), config.session()
    sender = Sender(PROTOCOL, plant)
    receiver = Receiver(PROTOCOL, PROTOCOL.received_by("TCU"), session=tcu)
    for k in range(3):
        _at(plant, k)
        _at(tcu, k)
        authentic, crypto = sender.frames(DriverInput(True, 30.0 + k, 0.0))
        assert receiver.accept(authentic) is None
        for i in range(PENDING_LIMIT - 1):  # pedal 100 %, a valid CRC, any counter
            burst = _forged(authentic, bytes={1: authentic.data[1] & 0xF0 | i % 15, 2: 0xE8})
            assert receiver.accept(burst) is None
        decoded = receiver.accept(crypto)
        assert decoded is not None and decoded.message.accel_pedal_pct == 30.0 + k
    assert receiver.stats.accepted == 3
    # the forged frames: rejected (mac) once each, as the real frame after them is taken
    assert dict(receiver.stats.rejected) == {"mac": 2 * (PENDING_LIMIT - 1)}


def test_decode_takes_the_run_s_epoch_not_a_replayed_earlier_tick(tmp_path, capsys) -> None:
    """`hil decode --key-file` on a log that starts with an earlier run's frames (the same key
    file, another epoch: a replay before the run's first tick): the run's own frames are
    authentic, the replayed ones not."""
    import re

    key = tmp_path / "master.key"
    key.write_text(MASTER.hex() + "\n")
    key.chmod(0o600)
    runs = []
    for name in ("earlier", "now"):
        folder = tmp_path / name
        scenario = load_scenario("launch_flat", ["run.duration_s=0.3"])
        simulate(scenario, folder, auth=run_auth(key_file=key))
        runs.append((folder / "bus.log").read_text().splitlines(keepends=True))
    earlier, now = runs
    replayed = earlier[40:80]  # a few steps of the earlier run, ticks included
    log = tmp_path / "attacked.log"
    log.write_text("".join(replayed + now))
    assert main(["decode", str(log), "--key-file", str(key)]) == 1
    summary = capsys.readouterr().err.splitlines()[-1]
    counts = {v: int(n) for n, v in re.findall(r"(\d+) (authentic|failed MAC|stale)", summary)}
    expected = (tmp_path / "now" / "bus.auth").read_text().splitlines().count("authentic")
    assert counts.get("authentic") == expected, summary
    replayed_auth = sum(
        1
        for line in replayed
        if line.split()[2][:3]
        in ("080", "081", "300", "301", "0C0", "0C1", "100", "101", "200", "203")
    )
    assert counts.get("failed MAC", 0) + counts.get("stale", 0) >= replayed_auth > 10, summary


def test_decode_with_a_key_of_a_no_auth_log_says_why_nothing_is_authentic(tmp_path, capsys):
    simulate(
        load_scenario("launch_flat", ["run.duration_s=0.2"]), tmp_path, auth=run_auth(no_auth=True)
    )
    key = tmp_path / "master.key"
    key.write_text(MASTER.hex())
    key.chmod(0o600)
    assert main(["decode", str(tmp_path / "bus.log"), "--key-file", str(key)]) == 1
    err = capsys.readouterr().err.splitlines()
    assert "no frame is authentic" in err[-2] and "--no-auth" in err[-2]
    assert "SecOC verified" in err[-1] and "failed MAC" in err[-1]
    assert main(["decode", str(tmp_path / "bus.log")]) == 0
    assert "MACs not verified" in capsys.readouterr().err.splitlines()[-1]


def test_monitor_says_it_does_not_verify_macs(udp_spec, capsys) -> None:
    assert main(["monitor", *udp_spec.to_cli_args(), "--duration", "0.05", "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert "SecOC MACs not verified" in err[-2] and "accepted" in err[-1]
