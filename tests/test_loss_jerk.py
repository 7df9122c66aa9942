"""The launch's comfort under 20 % random loss of the TCU's input frames (`hil sim` with a
fault hook): the TCU bridges a lost sample with its own models (the Kalman filter and the
wheel observer predict, no measurement update), so the jerk stays within the comfort goal of
issue 13 (10 m/s^3). Held values taken as new measurements corrupted the clutch-torque
estimate, delayed the kiss-point identification (the launch ran on the initial 4.5 mm) and
gave 12.0 and 10.6 m/s^3 for seeds 1 and 2 with this loss model (docs/architecture.md)."""

from __future__ import annotations

import random

import can
import pytest

from firmware_sim.values import TcuState
from hil.analysis.report import write_report
from hil.analysis.trace import load_trace
from hil.protocol import Protocol
from hil.run.sim import simulate
from hil.scenario.load import load_scenario

pytestmark = pytest.mark.slow

PROTOCOL = Protocol()
COMFORT_JERK_M_S3 = 10.0
"""Issue 13's launch-quality goal: max vehicle jerk, launch to lock-up + 1 s."""
#: What is lost at random. "frames": every frame delivered to the TCU but the clock (a lost
#: HIL_Tick is a lost step, not a lost sample): its four inputs and their SecOC crypto PDUs,
#: each lost on its own (a lost crypto PDU loses its frame too: 36 % per input). "inputs": the
#: four input frames only (tests/test_safe_reactions.py).
LOSSY_IDS = {
    "frames": {
        s.frame_id
        for name, s in PROTOCOL.specs.items()
        if "TCU" in s.receivers and not name.startswith("HIL_Tick")
    },
    "inputs": {
        PROTOCOL.spec(name).frame_id
        for name in ("ECU_EngineStatus", "PLANT_Driveline", "PLANT_Vehicle", "DRIVER_Input")
    },
}


def _lossy(ids: set[int], rate: float, seed: int, counts: dict[str, int]):
    rng = random.Random(seed)

    def hook(msg: can.Message) -> can.Message | None:
        if msg.arbitration_id not in ids:
            return msg
        counts["frames"] += 1
        if rng.random() < rate:
            counts["dropped"] += 1
            return None
        return msg

    return hook


# Before the fix (held values as measurements): 12.0, 10.6 and 20.4 m/s^3. Most seeds of
# "frames" lose an input with its crypto PDU often enough in a row during the launch for a
# timeout: a FAULT by design, the clutch opens (asserted absent below). Since protocol 1.8
# PLANT_Vehicle has a crypto PDU too (36 % loss per input for each of the four), 14 of seeds
# 1-16 do; 3 and 16 do not. Seed 3 loses inputs during the standstill learning: it re-learns
# before the launch.
@pytest.mark.parametrize(("lost", "seed"), [("frames", 3), ("frames", 16), ("inputs", 16)])
def test_the_jerk_under_20_percent_loss_stays_within_the_comfort_goal(tmp_path, lost, seed) -> None:
    counts = {"frames": 0, "dropped": 0}
    scenario = load_scenario("launch_flat", ["run.duration_s=4.5"])
    simulate(scenario, tmp_path, hooks={"tcu": _lossy(LOSSY_IDS[lost], 0.2, seed, counts)})
    assert counts["dropped"] / counts["frames"] == pytest.approx(0.2, abs=0.02), counts
    metrics = write_report(tmp_path)
    (launch,) = metrics["launches"]
    assert metrics["stalled"] is False and launch["lockup_time_s"] is not None, launch
    t, state = load_trace(tmp_path / "bus.log", PROTOCOL).get("TCU_ClutchCmd", "TcuState")
    assert TcuState.FAULT not in state[t >= launch["request_time_s"]], "a timeout in the launch"
    assert launch["max_jerk_m_s3"] <= COMFORT_JERK_M_S3, launch
