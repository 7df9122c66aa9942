"""Every frame in the log: the lockstep recorder under CPU load, and logs with gaps reported
by step (hil decode, hil report, metrics.json) with the figures kept off the gaps."""

from __future__ import annotations

import subprocess
import sys
import time

import can
import pytest

from hil.analysis.audit import StepSchedule, StepTracker
from hil.analysis.decode import decode_log, iter_frames
from hil.analysis.report import write_report
from hil.protocol.messages import HilTick
from hil.protocol.values import RunState
from hil.run.processes import run_processes
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

SHORT = ["run.duration_s=5.0"]  # the launch (request at 2.0 s) locks up at about 3.4 s
BURN_S = 600  # the CPU burners end by themselves at the latest after this


def _steps_of_every_message(log, protocol) -> dict[str, set[int]]:
    """Message name -> the steps (placed by HIL_Tick) it has frames in; every frame must decode."""
    summary = decode_log(log, protocol)
    assert summary.problems == 0, summary.text()
    tracker = StepTracker(StepSchedule(protocol))
    seen: dict[str, set[int]] = {}
    placed = []
    for _where, msg in iter_frames(log):
        placed += tracker.feed(msg.arbitration_id, bytes(msg.data))
    for p in placed + tracker.flush():
        if p.name is not None and (p.tick is None or p.tick.run_state is RunState.RUNNING):
            seen.setdefault(p.name, set()).add(p.step)
    return seen


UNDER_LOAD = "launch_flat"  # every message of the schedule, the launch locked up by 3.5 s
UNDER_LOAD_RUN = ["run.duration_s=4.0"]


@pytest.mark.slow
def test_a_lockstep_run_under_cpu_load_leaves_a_complete_log(protocol, udp_spec, tmp_path) -> None:
    burners = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                f"import time\nend = time.monotonic() + {BURN_S}\n"
                "while time.monotonic() < end: pass",
            ]
        )
        for _ in range(2)  # with the other test worker: more runnable processes than cores
    ]
    try:
        time.sleep(0.2)
        result = run_processes(
            UNDER_LOAD, UNDER_LOAD_RUN, udp_spec, tmp_path, clock="lockstep", out=None
        )
    finally:
        for p in burners:  # ours, by pid
            p.kill()
            p.wait(10)
    n = int(round(load_scenario(UNDER_LOAD, UNDER_LOAD_RUN).run.duration_s / 0.01))
    assert result.steps == n
    seen = _steps_of_every_message(tmp_path / "bus.log", protocol)
    schedule = StepSchedule(protocol)
    for name, period in schedule.period_steps.items():
        want = {k for k in range(n) if k % period == 0}
        assert seen.get(name, set()) >= want, (name, sorted(want - seen.get(name, set()))[:20])
    metrics = write_report(tmp_path)
    assert metrics["log_complete"] is True
    assert metrics["lost_frames"] == 0 and metrics["missing_steps"] == []
    assert metrics["steps_logged"] == [0, n - 1]
    assert metrics["lockup_reached"] is True


def _cut(log, first_s: float, end_s: float) -> int:
    lines = log.read_text().splitlines()
    keep = [x for x in lines if not first_s <= float(x.split(")")[0][1:]) < end_s]
    log.write_text("\n".join(keep) + "\n")
    return len(lines) - len(keep)


def test_a_log_with_a_gap_is_reported_by_step_and_its_figures_withheld(protocol, tmp_path) -> None:
    simulate(load_scenario("launch_flat", SHORT), tmp_path, seed=1)
    whole = write_report(tmp_path)
    assert whole["log_complete"] is True and whole["missing_steps"] == []
    assert whole["engagement_time_s"] is not None
    # 17 steps cut out of the launch, as the issue saw: the 4-bit counter wraps within the gap
    removed = _cut(tmp_path / "bus.log", 2.50, 2.67)
    # every 10 ms message of the 17 steps (13 messages, the recorder's HIL_LogAck and the 6
    # SecOC crypto PDUs each) and IdentStatus, LearnStatus and VehicleStatus at steps 250 and
    # 260: 17 x 20 + 3 x 2
    assert removed == 17 * 20 + 3 * 2
    summary = decode_log(tmp_path / "bus.log", protocol)
    assert summary.completeness.missing_steps == [[250, 266]]
    assert summary.completeness.lost_by_message["ECU_EngineStatus"] == 17
    assert summary.completeness.lost_by_message[HilTick.NAME] == 17
    assert summary.problems > 0
    metrics = write_report(tmp_path)
    assert metrics["log_complete"] is False
    assert metrics["missing_steps"] == [[250, 266]]
    assert metrics["lost_frames"] == removed - 17 * 2  # the recorder's acks are no node's frames
    assert metrics["engagement_time_s"] is None and metrics["max_jerk_m_s3"] is None
    assert metrics["launches"][0]["withheld"].endswith("steps 250-266")
    cli = subprocess.run(
        [sys.executable, "-m", "hil", "report", str(tmp_path)], capture_output=True, text=True
    )
    assert cli.returncode != 0 and "incomplete" in cli.stderr, cli.stderr
    cli = subprocess.run(
        [sys.executable, "-m", "hil", "decode", str(tmp_path / "bus.log"), "--format", "jsonl"],
        capture_output=True,
        text=True,
    )
    assert cli.returncode != 0 and "missing steps 250-266" in cli.stderr, cli.stderr[-400:]


def test_a_gap_made_by_fault_injection_is_listed_as_such(protocol, tmp_path) -> None:
    simulate(
        load_scenario("launch_flat", SHORT),
        tmp_path,
        seed=1,
        hooks={"recorder": _drop_between(protocol, 200, 202)},
    )
    metrics = write_report(tmp_path)
    assert metrics["injected_gap_steps"] == [[200, 202]]
    assert metrics["log_complete"] is True and metrics["lost_frames"] == 0
    assert (tmp_path / "faults.jsonl").read_text().count('"dropped"') >= 3 * 11


def _drop_between(protocol, first: int, last: int):  # noqa: ANN202
    """A recorder hook that drops every frame of steps first..last (from HIL_Tick: a plant
    frame belongs to the tick after it)."""
    tick_id = protocol.spec(HilTick.NAME).frame_id
    plant = set(StepSchedule(protocol).master_names) - {HilTick.NAME}
    plant_ids = {protocol.spec(n).frame_id for n in plant}
    state = {"tick": -1}

    def hook(msg: can.Message) -> can.Message | None:
        if msg.arbitration_id == tick_id:
            state["tick"] = protocol.decode(tick_id, bytes(msg.data)).message.step_index
            step = state["tick"]
        elif msg.arbitration_id in plant_ids:
            step = state["tick"] + 1
        else:
            step = state["tick"]
        return None if first <= step <= last else msg

    return hook


@pytest.mark.slow
def test_hil_monitor_records_every_frame_of_a_run_into_mf4(protocol, udp_spec, tmp_path) -> None:
    pytest.importorskip("asammdf", reason="the mf4 extra is not installed")
    import threading

    from hil.run.monitor import monitor

    ready, out = threading.Event(), {}
    log = tmp_path / "monitor.mf4"
    schedule = StepSchedule(protocol)
    # every step's frames, the final tick and its crypto PDU, and the recorder's acknowledgement
    # of each step (HIL_LogAck and its crypto PDU)
    expected = sum(len(schedule.expected(k)) for k in range(250)) + 2 + 2 * 250
    thread = threading.Thread(
        target=lambda: out.setdefault(
            "stats",
            monitor(
                udp_spec, protocol, duration_s=120.0, max_frames=expected, log_path=log, ready=ready
            ),
        ),
        daemon=True,
    )
    thread.start()
    assert ready.wait(30)
    result = run_processes(
        "launch_flat",
        ["run.duration_s=2.5"],
        udp_spec,
        tmp_path / "run",
        clock="lockstep",
        out=None,
    )
    thread.join(120)
    assert not thread.is_alive()
    assert result.steps == 250
    frames = list(can.LogReader(log))
    assert len(frames) == out["stats"].frames == expected == result.frames  # the same frames
    assert out["stats"].completeness.complete and out["stats"].lost == 0
    summary = decode_log(log, protocol)
    assert summary.completeness.complete and summary.problems == 0, summary.text()
