"""The CAN wire model in the loop (``run.wire``, `hil.run.wire`): the default run's bus load
against the closed form computed here from the DBC, a 1 kHz flood of a low id that delays the
rig's frames and changes nothing the nodes see, a 4 kHz flood that starves them (frames lost
on the wire, the TCU's FAULT), a lockstep run of processes equal to ``hil sim`` on the wire
(frames, delivery times and the wire's figures), the gateway's wire in wall time, and the
runs that refuse a wire."""

from __future__ import annotations

import json
import threading
import time

import can
import cantools
import pytest

from firmware_sim.values import TcuState
from hil.analysis.decode import iter_frames
from hil.analysis.report import write_report
from hil.analysis.trace import load_trace, trace_differences
from hil.data import data_path
from hil.faults.gateway import GatewayWire
from hil.faults.spec import parse_fault
from hil.protocol import Protocol
from hil.run.keys import run_auth
from hil.run.processes import run_processes
from hil.run.sim import simulate
from hil.scenario.load import load_scenario
from hil.transport.can_wire import frame_bits

WIRE = "run.wire=can500k"
BITRATE = 500_000


def _flood(rate_hz: float, start_s: float, duration_s: float) -> list:
    return [
        parse_fault(f"flood:id=0x050,rate_hz={rate_hz},start_s={start_s},duration_s={duration_s}")
    ]


def _sim(folder, duration_s: float, faults=(), **kwargs) -> dict:
    scenario = load_scenario("launch_flat", [f"run.duration_s={duration_s}", WIRE])
    simulate(scenario, folder, seed=1, faults=list(faults), **kwargs)
    return json.loads((folder / "wire.json").read_text())


def _closed_form_load() -> float:
    """Every frame the DBC gives a cycle time and a rig node as sender, at its worst-case bits
    (11-bit id: 47 + 8 n bits with the interframe space, plus (34 + 8 n - 1) // 4 stuff bits)."""
    db = cantools.database.load_file(str(data_path("dbc", "clutch_hil.dbc")))
    bits_per_s = 0.0
    for m in db.messages:
        if m.cycle_time and set(m.senders) <= {"PLANT", "ECU", "TCU"}:
            n = m.length
            bits_per_s += (47 + 8 * n + (34 + 8 * n - 1) // 4) * 1000.0 / m.cycle_time
    return bits_per_s / BITRATE


@pytest.fixture(scope="module")
def quiet(tmp_path_factory):
    """A 1 s run on the wire without traffic from outside: its folder and wire.json."""
    folder = tmp_path_factory.mktemp("quiet")
    return folder, _sim(folder, 1.0)


def test_the_default_run_s_bus_load_is_the_closed_form(quiet) -> None:
    wire = quiet[1]
    closed = 100.0 * _closed_form_load()
    assert closed == pytest.approx(47.8, abs=0.05)  # the figure of docs/measurements.md
    assert wire["bus_load_worst_case_pct"] == pytest.approx(closed, abs=1.0)
    # the frames' own stuffing: below the worst case, above no stuff bits at all
    assert 0.80 * closed < wire["bus_load_pct"] < wire["bus_load_worst_case_pct"]
    assert wire["late"] == wire["lost"] == 0
    clutch = wire["messages"]["TCU_ClutchCmd"]
    assert clutch["frames"] == 100
    # the TCU's frames go at 5 ms; the clutch command's own 8 bytes at least
    assert clutch["p50_ms"] >= frame_bits(0x100, bytes(8)) * 0.8 / BITRATE * 1e3


def _proto() -> Protocol:
    return Protocol.shared()


def test_the_wire_without_traffic_from_outside_changes_no_frame(quiet, tmp_path) -> None:
    """The rig's own frames fit the 500 kbit/s wire: each node has its inputs by its phase."""
    simulate(load_scenario("launch_flat", ["run.duration_s=1.0"]), tmp_path, seed=1)
    assert trace_differences(tmp_path / "bus.log", quiet[0] / "bus.log", _proto()) == []


def test_a_1khz_flood_of_a_low_id_delays_the_rig_s_frames(quiet, tmp_path) -> None:
    folder, quiet = quiet
    flooded = _sim(tmp_path / "flood", 1.0, _flood(1000, 0.1, 0.8))
    for name in ("TCU_ClutchCmd", "ECU_EngineStatus", "PLANT_Crank"):
        q, f = quiet["messages"][name], flooded["messages"][name]
        assert f["p99_ms"] - q["p99_ms"] >= 0.2, (name, q, f)
        assert f["max_ms"] < 5.0  # a frame waits for a flood frame, not a step
    assert flooded["late"] == flooded["lost"] == 0
    assert flooded["bus_load_pct"] > quiet["bus_load_pct"] + 20.0  # 1000 frames of ~0.25 ms
    # every frame still comes before the step that needs it: the nodes saw the same frames
    # (the flood's own, of no DBC message, are the log's one difference)
    diffs = trace_differences(folder / "bus.log", tmp_path / "flood" / "bus.log", _proto())
    assert diffs == ["<problems>: 0 frames vs 1"]


def test_a_4khz_flood_starves_the_rig_and_the_tcu_reacts(tmp_path) -> None:
    folder = tmp_path / "starved"
    wire = _sim(folder, 1.5, _flood(4000, 0.5, 0.5))
    rows = wire["messages"]
    for name in ("TCU_ClutchCmd", "ECU_EngineStatus", "PLANT_Driveline", "HIL_Tick"):
        assert rows[name]["lost"] >= 30, (name, rows[name])  # starved: full transmit queues
        assert rows[name]["max_ms"] > 10.0, (name, rows[name])  # the queued ones late by steps
    tcu = json.loads((folder / "nodes" / "tcu.json").read_text())
    timeouts = {e["message"]: e["t_s"] for e in tcu["events"] if e["event"] == "timeout"}
    assert 0.5 < timeouts["ECU_EngineStatus"] <= 0.55, timeouts
    metrics = write_report(folder, figures=False)
    assert metrics["log_complete"] is True  # the gaps are the wire's (wire.json gap_steps)
    assert metrics["wire_lost"] == wire["lost"]
    series = load_trace(folder / "bus.log", _proto()).series["TCU_ClutchCmd"]
    faulted = series["t_s"][series["TcuState"] == int(TcuState.FAULT)]
    assert len(faulted) and faulted.min() >= 0.5, "the TCU never went to FAULT in the flood"


@pytest.mark.slow
def test_lockstep_processes_on_the_wire_equal_hil_sim_on_it(udp_spec, tmp_path) -> None:
    """Frame by frame, at the same delivery times, with the same wire figures: the same key for
    both runs, so that the MACs (and with them the frames' stuff bits) are the same."""
    overrides = ["run.duration_s=1.0", WIRE]
    faults = _flood(4000, 0.4, 0.3)
    auth = run_auth()
    simulate(
        load_scenario("launch_flat", overrides),
        tmp_path / "sim",
        seed=3,
        run_id=77,
        faults=faults,
        auth=auth,
    )
    run_processes(
        "launch_flat", overrides, udp_spec, tmp_path / "run", clock="lockstep", seed=3,
        out=None, run_id=77, faults=faults, auth=auth,
    )  # fmt: skip
    assert (
        trace_differences(tmp_path / "sim" / "bus.log", tmp_path / "run" / "bus.log", _proto())
        == []
    )
    a, b = (json.loads((tmp_path / d / "wire.json").read_text()) for d in ("sim", "run"))
    assert a == b
    assert a["lost"] > 0  # not vacuous: the flood starved the rig for a while
    frames = [
        [
            (round(m.timestamp, 7), m.arbitration_id)
            for _, m in iter_frames(tmp_path / d / "bus.log")
        ]
        for d in ("sim", "run")
    ]
    assert frames[0] == frames[1]


def test_a_wire_is_refused_where_it_cannot_run(tmp_path, capsys) -> None:
    from hil.cli import main

    assert main(["sim", "--wire", "can9k", "--out", str(tmp_path / "a")]) == 2
    assert "run.wire: one of none, can125k" in capsys.readouterr().err
    realtime = ["run", "--clock", "realtime", "--wire", "can500k", "--listen", "0"]
    assert main([*realtime, "--out", str(tmp_path / "b")]) == 2
    assert "simulated time: hil sim or --clock lockstep" in capsys.readouterr().err
    restart = "restart:node=tcu,start_s=1,duration_s=0.5"
    assert main(["sim", "--wire", "can500k", "--fault", restart, "--out", str(tmp_path / "c")]) == 2
    assert "restarted node" in capsys.readouterr().err


def test_the_gateway_s_wire_forwards_each_frame_once_its_bits_have_crossed() -> None:
    """In wall time (the order between the sides depends on when frames come: `Wire` itself is
    tested in test_can_wire.py); a side's own frames keep their order."""
    wire = GatewayWire(BITRATE, "can500k")
    got: list[tuple[float, int]] = []
    lock = threading.Lock()

    def out(frame: can.Message) -> None:
        with lock:
            got.append((time.monotonic(), frame.arbitration_id))

    start = time.monotonic()
    sent = (("vehicle", 0x300), ("vehicle", 0x400), ("bench", 0x100), ("vehicle", 0x080))
    for side, fid in sent:
        wire.put(can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False), side, out)
    stop = threading.Event()
    pump = threading.Thread(target=wire.pump, args=(stop,))
    pump.start()
    deadline = time.monotonic() + 10.0
    while len(got) < len(sent) and time.monotonic() < deadline:
        time.sleep(0.005)
    stop.set()
    pump.join(10.0)
    ids = [fid for _, fid in got]
    assert sorted(ids) == sorted(f for _, f in sent)
    assert [f for f in ids if f != 0x100] == [0x300, 0x400, 0x080]  # the vehicle side's order
    all_bits = sum(frame_bits(f, bytes(8)) for _, f in sent) / BITRATE
    assert got[-1][0] - start >= all_bits * 0.99  # the last not before every frame's bits
    assert set(wire.summary()["messages"]) == {"0x080", "0x100", "0x300", "0x400"}
