"""A run folder keeps the DBC it was made with (``clutch_hil.dbc``), and `hil report` and
`hil decode` on the folder (or on its bus.log) decode with that copy: a folder of an older
protocol stays readable; a folder without a copy is decoded with the packaged DBC."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from e2e.p01 import e2e_p01_protect

from hil.analysis.report import load_trace, write_report
from hil.cli import main
from hil.protocol import Protocol
from hil.protocol.receiver import MAX_DELTA_COUNTER
from hil.run.keys import run_auth
from hil.run.sim import simulate
from hil.runfolder.dbc import DBC_FILE, folder_dbc, run_protocol
from hil.scenario.load import load_scenario

OLD_DBC = Path(__file__).parent / "data" / "clutch_hil_1.5.dbc"
"""The DBC of protocol 1.5, as the repository had it before 1.6."""


def _decoded(capsys, *args: str) -> tuple[int, list[dict], str]:
    code = main(["decode", *args, "--format", "jsonl"])
    out, err = capsys.readouterr()
    return code, [json.loads(x) for x in out.splitlines()], err


def test_a_run_folder_whose_dbc_differs_is_decoded_with_its_own(tmp_path, capsys) -> None:
    simulate(load_scenario("launch_flat", ["run.duration_s=0.6"]), tmp_path, seed=1)
    dbc = tmp_path / DBC_FILE
    assert folder_dbc(tmp_path) == dbc == folder_dbc(tmp_path / "bus.log")
    # another protocol in the folder: its own VERSION, the kiss point at 2 um per bit
    text = dbc.read_text().replace('VERSION "clutch-hil 1.9"', 'VERSION "clutch-hil 1.5.9"')
    old = ' SG_ KissPointEstimate : 0|16@1+ (0.001,0) [0|10] "mm"'
    assert old in text
    dbc.write_text(text.replace(old, ' SG_ KissPointEstimate : 0|16@1+ (0.002,0) [0|20] "mm"'))
    packaged = write_report(tmp_path, Protocol())
    own = write_report(tmp_path)  # the folder's DBC by default
    assert (own["protocol"], packaged["protocol"]) == ("clutch-hil 1.5.9", "clutch-hil 1.9")
    assert own["kisspoint_estimate_mm"] == pytest.approx(2 * packaged["kisspoint_estimate_mm"])
    assert own["kisspoint_estimate_mm"] > 1.0
    assert own["frames_logged"] == packaged["frames_logged"] and own["log_complete"] is True
    for target in (tmp_path, tmp_path / "bus.log"):  # the folder, or the log inside it
        code, frames, err = _decoded(capsys, str(target), "--messages", "TCU_IdentStatus")
        assert code == 0 and len(frames) == 6, err
        assert f"decoded with the run folder's DBC {dbc} (clutch-hil 1.5.9)" in err
        values = {f["signals"]["KissPointEstimate"] for f in frames}
        assert values == {2 * packaged["kisspoint_estimate_mm"]}
    # --dbc still wins
    packaged_dbc = str(Protocol().dbc_path)
    code, frames, err = _decoded(
        capsys, str(tmp_path), "--dbc", packaged_dbc, "--messages", "0x400"
    )
    assert code == 0 and "run folder's DBC" not in err
    assert {f["signals"]["KissPointEstimate"] for f in frames} == {
        packaged["kisspoint_estimate_mm"]
    }


def _crank_of_1_5(line: str) -> str:
    """A candump line; PLANT_Crank (0x202) cut to its 4 bytes of 1.5, its E2E CRC again."""
    stamp, channel, frame, *rest = line.split()
    frame_id, data = frame.split("#")
    if frame_id != "202":
        return line
    short = bytearray(bytes.fromhex(data)[:4])
    e2e_p01_protect(short, 0x202, increment_counter=False)
    return " ".join([stamp, channel, f"{frame_id}#{short.hex().upper()}", *rest])


def test_a_run_folder_of_protocol_1_5_stays_readable(tmp_path, capsys) -> None:
    """A 1.5 folder: its log has neither TCU_LearnStatus nor HIL_TruthVehicle and its DBC
    knows neither TcuState 6 nor FaultCode 9 (so no typed class fits TCU_ClutchCmd and
    TCU_Diag: they decode to plain ones)."""
    simulate(
        load_scenario("launch_flat", ["run.duration_s=2.3"]), tmp_path, seed=1,
        auth=run_auth(no_auth=True),
    )  # fmt: skip
    new = load_trace(tmp_path / "bus.log", Protocol())
    # what a 1.5 rig logged: the same frames without the messages of 1.6 and 1.7, and
    # PLANT_Crank in its 4 bytes (1.8 gave it 8: room for an in-frame MAC)
    lines = (tmp_path / "bus.log").read_text().splitlines()
    old_lines = [
        _crank_of_1_5(x) for x in lines if x.split()[2].split("#")[0] not in ("402", "403", "7F3")
    ]
    # HIL_TruthVehicle per step, LearnStatus and VehicleStatus every 10th
    assert len(lines) - len(old_lines) == 230 + 2 * 23
    (tmp_path / "bus.log").write_text("\n".join(old_lines) + "\n")
    shutil.copyfile(OLD_DBC, tmp_path / DBC_FILE)
    protocol = run_protocol(tmp_path)
    assert protocol.version == "clutch-hil 1.5" and "TCU_LearnStatus" not in protocol.specs
    assert protocol.message_type("TCU_ClutchCmd").__name__ == "Generic_TCU_ClutchCmd"
    # frames a 1.5 logger would not take (a learning TCU's state 6, the drag code 9)
    beyond = int((new.series["TCU_ClutchCmd"]["TcuState"] > 5).sum()) + int(
        (new.series["TCU_Diag"]["FaultCode"] > 8).sum()
    )
    metrics = write_report(tmp_path)
    assert metrics["protocol"] == "clutch-hil 1.5"
    assert metrics["frames_logged"] == len(old_lines)
    # after the one run of `beyond` frames it could not take (the learning), the next frame's
    # alive counter (modulo 15) jumps by beyond + 1 from the last one taken: more than the
    # receiver's max_delta_counter, or none (a repeat), rejects that frame too
    jump = (beyond + 1) % 15
    repeated = int(not 1 <= jump <= MAX_DELTA_COUNTER)
    assert metrics["frames_rejected"] == beyond + repeated
    assert [x["request_time_s"] for x in metrics["launches"]] == [2.0]
    assert metrics["min_engine_speed_rad_s"] == pytest.approx(
        float(new.series["HIL_TruthEngine"]["MinEngineSpeed"].min())
    )
    if not beyond:
        assert metrics["log_complete"] is True and metrics["lost_frames"] == 0
    # read with today's DBC instead, the 1.5 log lacks a frame of two messages at every step
    today = write_report(tmp_path, Protocol())
    assert today["log_complete"] is False and today["lost_frames"] >= 230
    code, frames, err = _decoded(capsys, str(tmp_path), "--messages", "TCU_ClutchCmd")
    assert "(clutch-hil 1.5)" in err and len(frames) == 230 - beyond - repeated
    assert code == (1 if beyond else 0)
    assert {f["choices"]["TcuState"] for f in frames} <= {"Idle", "Launch", "LockUp", "Engaged"}


def test_a_folder_without_a_copy_is_decoded_with_the_packaged_dbc(tmp_path, capsys) -> None:
    simulate(load_scenario("launch_flat", ["run.duration_s=0.3"]), tmp_path, seed=2)
    (tmp_path / DBC_FILE).unlink()  # as every folder before 1.6
    assert folder_dbc(tmp_path) is None
    assert run_protocol(tmp_path).dbc_path == Protocol().dbc_path
    assert write_report(tmp_path)["protocol"] == "clutch-hil 1.9"
    code, frames, err = _decoded(capsys, str(tmp_path / "bus.log"), "--messages", "TCU_LearnStatus")
    assert code == 0 and len(frames) == 3 and "run folder's DBC" not in err
    assert main(["decode", str(tmp_path / "nodes")]) == 2  # a folder without a bus.log
    assert "no bus.log" in capsys.readouterr().err


def test_a_shared_protocol_is_compiled_once_per_dbc_and_is_its_users_own(tmp_path) -> None:
    """`Protocol.shared` (a campaign worker's cells): one compile per DBC content, and nothing
    one user sets on its protocol reaches another's."""
    first, second = Protocol.shared(), Protocol.shared()
    assert first is not second and first.codecs["HIL_Tick"] is second.codecs["HIL_Tick"]
    first.frame_memo = {}
    del first.codecs["HIL_Tick"]
    assert second.frame_memo is None and "HIL_Tick" in second.codecs
    assert "HIL_Tick" in Protocol.shared().codecs
    copy = tmp_path / DBC_FILE
    shutil.copyfile(second.dbc_path, copy)
    lenient = Protocol.shared(copy, lenient=True)
    assert lenient.dbc_path == copy and lenient.version == second.version
    copy.write_text(copy.read_text().replace('VERSION "clutch-hil 1.9"', 'VERSION "other 9"'))
    assert Protocol.shared(copy, lenient=True).version == "other 9"  # another DBC: compiled
