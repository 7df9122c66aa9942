"""`hil export mf4` (`hil.analysis.mf4`) read back with asammdf equals `hil decode` on every
signal of a run: values, times, units and value tables; the SecOC verdicts and the fault
record are channels too."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict

import numpy as np
import pytest

from hil.faults.spec import parse_fault
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

asammdf = pytest.importorskip("asammdf", reason="the dev extra brings asammdf (python-can[mf4])")

SPOOF = (
    "spoof:message=TCU_ClutchCmd,rate_hz=100,signals=ThrowoutPosCmd=10.0,start_s=1.0,duration_s=0.2"
)


def _hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=300
    )


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mf4")
    simulate(
        load_scenario("launch_flat", ["run.duration_s=1.5"]),
        folder,
        seed=1,
        faults=[parse_fault(SPOOF)],
    )
    done = _hil("export", "mf4", str(folder))
    assert done.returncode == 0, done.stderr
    return folder


def test_every_signal_equals_hil_decode(run) -> None:
    decoded = _hil("decode", str(run), "--format", "jsonl")
    rows: dict[str, list[dict]] = defaultdict(list)
    for line in decoded.stdout.splitlines():
        record = json.loads(line)
        rows[record["message"]].append(record)
    mdf = asammdf.MDF(str(run / "signals.mf4"))
    channels = 0
    for message, records in rows.items():
        t = np.array([r["timestamp"] for r in records])
        for signal in records[0]["signals"]:
            got = mdf.get(f"{message}.{signal}", raw=True)
            want = np.array([r["signals"][signal] for r in records], dtype=float)
            assert np.array_equal(got.samples.astype(float), want), (message, signal)
            assert np.allclose(got.timestamps, t, atol=1e-9), (message, signal)
            channels += 1
    assert channels >= 80 and len(rows) >= 20  # (90 signals of 23 messages at protocol 1.9)
    assert mdf.get("PLANT_Crank.CrankSpeed").unit == "rad/s"
    state = mdf.get("TCU_ClutchCmd.TcuState")  # the value table as text
    assert b"Idle" in set(state.samples.tolist())
    verdicts = set(mdf.get("TCU_ClutchCmd.SecOC").samples.tolist())
    assert verdicts == {b"authentic"}  # the forged ones are no message's
    # each frame its own verdict (bus.auth): the logger-only truth is not authenticated
    assert set(mdf.get("HIL_Truth.SecOC").samples.tolist()) == {b"not authenticated"}


def test_the_forged_frames_and_the_fault_record_are_channels(run) -> None:
    mdf = asammdf.MDF(str(run / "signals.mf4"))
    forged = mdf.get("SecOC_rejected.Id")
    assert set(forged.samples.tolist()) == {0x100} and len(forged.samples) == 20
    assert set(mdf.get("SecOC_rejected.SecOC").samples.tolist()) == {b"failed MAC"}
    events = (run / "faults.jsonl").read_text().splitlines()
    faults = mdf.get("Faults.Fault")
    assert len(faults.samples) == len(events) == 20
    assert faults.samples[0].decode().startswith("spoof:message=TCU_ClutchCmd")
    assert faults.timestamps[0] == pytest.approx(1.0)


def test_a_folder_without_a_log_is_exit_2(tmp_path) -> None:
    done = _hil("export", "mf4", str(tmp_path))
    assert done.returncode == 2 and "no bus.log" in done.stderr
