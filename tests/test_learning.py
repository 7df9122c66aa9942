"""The standstill learning of the kiss point and the friction scale (firmware_sim.tcu.learning,
firmware_sim.tcu.adaptation), closed loop against the plant (in-process, through the DBC codec):
what it learns against the plant's truth, what it never does to a held car and an idling engine,
and its pure helpers."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.tcu.learning import LearnParams, _bridged, creeping
from firmware_sim.tcu.params import TcuParams
from firmware_sim.values import LearnState, TcuState
from hil.run.closedloop import run_closed_loop
from hil.scenario.load import load_scenario

P = TcuParams()
IDLE_RAD_S = 83.8
NOMINAL_MU = 0.40


def _learned(overrides: list[str], duration_s: float = 2.1):
    scenario = load_scenario("launch_flat", [f"run.duration_s={duration_s}", *overrides])
    return run_closed_loop(scenario, seed=3, quantise=True)


@pytest.mark.parametrize(
    ("guess_mm", "kiss_mm", "mu_factor"),
    [(6.0, 3.5, 0.8), (3.0, 4.9, 1.2), (5.25, 3.85, 1.1)],
)
def test_the_learning_finds_kiss_point_and_friction_before_the_launch(guess_mm, kiss_mm, mu_factor):
    tr = _learned(
        [
            f"tcu.kisspoint_initial_mm={guess_mm}",
            f"clutch.kiss_point_mm={kiss_mm}",
            f"clutch.mu={NOMINAL_MU * mu_factor}",
        ]
    )
    t, learning = tr.time_s, tr.state == TcuState.LEARNING
    request = int(np.flatnonzero(tr.launch_request > 0.5)[0])
    assert tr.learn_state[request - 1] == LearnState.LEARNED
    assert abs(tr.kisspoint_used_mm[request - 1] - kiss_mm) <= 0.05
    assert abs(tr.friction_scale[request - 1] / mu_factor - 1.0) <= 0.15
    # never parked at the unverified guess before the first learning
    first = int(np.flatnonzero(learning)[0])
    assert np.all(tr.throwout_cmd_mm[5:first] <= P.ident.lower_mm - P.learn.park_below_lower_mm)
    # at most 1.2 s; the held wheel never moved; the engine never below 90 % of idle
    assert np.count_nonzero(learning) * tr.dt_s <= 1.2
    assert np.all(tr.true_wheel_held[first:request] > 0.5)
    assert np.max(np.abs(tr.true_wheel_speed_rad_s[first:request])) < 1e-6
    assert np.min(tr.true_engine_speed_rad_s[first:request]) >= 0.9 * IDLE_RAD_S
    # outside the learning the standing clutch transmits nothing that matters
    idle = ~learning[:request] & (t[:request] > 0.1)
    assert np.max(np.abs(tr.true_clutch_torque_nm[:request][idle])) < 5.0


def test_a_launch_request_ends_the_learning_within_one_step():
    tr = _learned(["driver.launch_time_s=0.7"], duration_s=1.2)
    request = int(np.flatnonzero(tr.launch_request > 0.5)[0])
    assert tr.state[request - 1] == TcuState.LEARNING, "the learning was under way"
    assert tr.state[request + 1] == TcuState.LAUNCH, "ended in the step after the request"
    assert tr.learn_state[request + 2] == LearnState.INTERRUPTED


def test_without_a_brake_the_wheel_is_not_risked():
    """No brake: what the rolling resistance holds (about 3.4 Nm at the clutch) is less than
    the approach would overshoot, so no learning starts; the clutch stays open."""
    tr = _learned(["driver.brake_hold_pct=0.0"], duration_s=1.9)
    assert not np.any(tr.state == TcuState.LEARNING)
    assert np.max(np.abs(tr.true_wheel_speed_rad_s)) < 1e-6
    assert np.max(tr.true_clutch_torque_nm) < 1.0


def test_creep_is_told_from_sensor_noise():
    lp = LearnParams()
    rng = np.random.default_rng(7)
    n = lp.creep_steps
    for noise in (0.03, 0.09):  # nominal and x3
        still = [list(noise * rng.standard_normal(n)) for _ in range(2000)]
        assert not any(creeping(v, lp) for v in still)
    creep = list(0.08 + 0.03 * rng.standard_normal(n))
    assert creeping(creep, lp)
    assert not creeping(creep[:-1], lp), "too few readings"


def test_lost_frames_are_interpolated_not_held():
    fresh = np.array([True, False, False, True, True])
    assert _bridged([0.0, 0.0, 0.0, 3.0, 4.0], fresh) == pytest.approx([0, 1, 2, 3, 4])
    assert _bridged([1.0, 2.0], np.array([True, True])) == pytest.approx([1, 2])
