"""Recording with hil.run.logfile and decoding with `hil decode` and `python -m cantools decode`."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hil.cli import main
from hil.protocol import Sender
from hil.run.logfile import Recorder
from hil.run.monitor import example_signals

DBC = Path(__file__).resolve().parents[1] / "dbc" / "clutch_hil.dbc"


def _record(protocol, path: Path, cycles: int = 3) -> list[can.Message]:
    sender = Sender(protocol)
    sent = []
    with Recorder(path) as rec:
        for k in range(cycles):
            for name in protocol.specs:
                msg = sender.message(name, example_signals(protocol, name, k))
                msg.timestamp = 1000.0 + 0.01 * k
                msg.channel = "ff15::1"  # a transport address must not leak into the log
                rec.on_message_received(msg)
                sent.append(msg)
    return sent


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_recorder_writes_candump_flushed_per_frame(protocol, tmp_path) -> None:
    path = tmp_path / "bus.log"
    rec = Recorder(path)
    msg = Sender(protocol).message("PLANT_Crank", {"CrankSpeed": 83.8})
    msg.timestamp = 5.0
    rec.on_message_received(msg)
    # Readable before stop(): nothing waits in a buffer.
    assert path.read_text().startswith("(5.000000) can0 202#")
    rec.stop()


def test_log_decodes_with_hil_decode_in_every_format(protocol, tmp_path, capsys) -> None:
    path = tmp_path / "bus.log"
    sent = _record(protocol, path)
    code, out, err = _run(capsys, "decode", str(path), "--format", "jsonl")
    assert code == 0, err
    records = [json.loads(line) for line in out.splitlines()]
    assert len(records) == len(sent)
    by_name = {}
    for r in records:
        by_name.setdefault(r["message"], r)
    values = example_signals(protocol, "ECU_EngineStatus", 0)
    for key, value in values.items():
        assert by_name["ECU_EngineStatus"]["signals"][key] == pytest.approx(value, abs=1e-6)
    assert f"{len(sent)} frames, {len(sent)} decoded" in err

    code, out, _ = _run(capsys, "decode", str(path), "--format", "csv", "--messages", "PLANT_Crank")
    rows = list(csv.DictReader(io.StringIO(out)))
    assert code == 0 and {r["message"] for r in rows} == {"PLANT_Crank"}
    assert {r["signal"] for r in rows} == {
        "AliveCounter",
        "CrankSpeed",
    }  # the CRC checked, not shown
    assert [r["value"] for r in rows if r["signal"] == "AliveCounter"] == ["0", "1", "2"]

    code, out, _ = _run(capsys, "decode", str(path), "--messages", "0x300")
    assert code == 0 and out.count("DRIVER_Input") == 3 and "AccelPedal=" in out


def test_log_decodes_with_cantools(protocol, tmp_path) -> None:
    path = tmp_path / "bus.log"
    sent = _record(protocol, path)
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
        input=path.read_text(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == len(sent)
    assert all("Unknown frame id" not in line for line in lines)
    crank = next(line for line in lines if "PLANT_Crank(" in line)
    assert "CrankSpeed:" in crank


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".trc", ".csv"])
def test_other_python_can_formats_decode(protocol, tmp_path, capsys, suffix) -> None:
    path = tmp_path / f"bus{suffix}"
    sent = _record(protocol, path)
    code, _, err = _run(capsys, "decode", str(path))
    assert code == 0, err
    assert f"{len(sent)} frames, {len(sent)} decoded" in err


def test_corrupt_lines_and_frames_are_reported_per_line(protocol, tmp_path, capsys) -> None:
    path = tmp_path / "bad.log"
    _record(protocol, path, cycles=2)
    lines = path.read_text().splitlines()
    n = len(lines)
    lines[1] = "this is not a candump line"
    # Corrupt the CRC of line 4 and give line 6 an unknown id.
    stamp, chan, frame, rx = lines[3].split()
    ident, data = frame.split("#")
    lines[3] = f"{stamp} {chan} {ident}#{int(data[:2], 16) ^ 0xFF:02X}{data[2:]} {rx}"
    lines[5] = "(1000.0) can0 555#0011223344556677 R"
    lines.append("(1000.02) can0 0C0#12")  # truncated last frame
    path.write_text("\n".join(lines) + "\n")
    code, out, err = _run(capsys, "decode", str(path))
    assert code == 1
    assert "line 2: cannot parse" in err
    assert "line 4: frame 0x" in err and "CRC error" in err
    assert "line 6: frame 0x555: unknown id" in err
    assert f"line {n + 1}: frame 0x0C0: wrong length" in err
    assert "1 corrupt lines" in err and "1 CRC error" in err and "1 unknown id" in err
    assert out.count("\n") == n - 3  # every good frame still decoded


def test_garbage_and_missing_files_are_clear_errors(tmp_path, capsys) -> None:
    garbage = tmp_path / "garbage.log"
    garbage.write_bytes(bytes(range(256)) * 4)
    code, _, err = _run(capsys, "decode", str(garbage))
    assert code == 2 and "not a candump log" in err and "Traceback" not in err

    text = tmp_path / "text.log"
    text.write_text("hello\nworld\n")
    code, _, err = _run(capsys, "decode", str(text))
    assert code == 2 and "no readable CAN frame" in err

    code, _, err = _run(capsys, "decode", str(tmp_path / "missing.log"))
    assert code == 2 and "no such file" in err

    bad_blf = tmp_path / "bad.blf"
    bad_blf.write_bytes(b"LOGG" + bytes(40))
    code, _, err = _run(capsys, "decode", str(bad_blf))
    assert code == 2 and "Traceback" not in err


def test_truncated_binary_log_reports_where_it_ends(protocol, tmp_path, capsys) -> None:
    path = tmp_path / "bus.blf"
    _record(protocol, path, cycles=30)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    code, _, err = _run(capsys, "decode", str(path))
    assert code == 1 and "Traceback" not in err
    assert "truncated: the header declares" in err and "file truncated or corrupt" in err


def test_unknown_message_filter_is_rejected(protocol, tmp_path, capsys) -> None:
    path = tmp_path / "bus.log"
    _record(protocol, path, cycles=1)
    code, _, err = _run(capsys, "decode", str(path), "--messages", "NoSuch")
    assert code == 2 and "NoSuch" in err
