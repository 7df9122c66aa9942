"""The TCU's per-step scalar forms equal their vectorised numpy forms bit for bit.

`LaunchPlan.samples` (the plan over the MPC horizon, one time after the other) against
`references_and_rates`; `InputFeedForward.targets_flat` against `targets_of`; `LaunchMpc.solve_data`
on `data_of` against `solve` on the same values (random plans, times and data, seeded).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.tcu.feedforward import InputFeedForward
from firmware_sim.tcu.mpc import LaunchMpc
from firmware_sim.tcu.params import TcuParams
from firmware_sim.tcu.references import LaunchPlan, plan_launch

P = TcuParams()


def _random_plans(rng: np.random.Generator, n: int) -> list[LaunchPlan]:
    plans = []
    for _ in range(n):
        start = float(rng.uniform(0.0, 5.0))
        started = rng.random() < 0.8
        plan = plan_launch(
            P,
            start,
            float(rng.uniform(0.0, 110.0)),
            float(rng.uniform(60.0, 200.0)),
            float(rng.choice([0.0, rng.uniform(-5.0, 80.0)])),
            clutch_start_time_s=start + float(rng.uniform(0.0, 0.5)) if started else None,
        )
        plans.append(plan)
    return plans


def _bits(values) -> list[float]:
    return [float(v) for v in values]


def test_the_plans_scalar_samples_equal_its_vectorised_references_and_rates() -> None:
    rng = np.random.default_rng(11)
    for plan in _random_plans(rng, 200):
        # the horizon's grid at random steps, and times all over the launch (before, after)
        t_k = plan.start_time_s + float(rng.uniform(-0.1, 3.0))
        grid = t_k + P.dt_s * np.r_[0.0, np.arange(2, 12), 1.5 + np.arange(10)]
        spread = plan.start_time_s + rng.uniform(-0.5, 4.0, size=200)
        for times in (grid, spread, np.array([plan.start_time_s, plan.lockup_time_s])):
            vectorised = plan.references_and_rates(times)
            scalar = list(zip(*plan.samples(times.tolist()), strict=True))
            for vec, sca in zip(vectorised, scalar, strict=True):
                assert _bits(vec) == list(sca)


def test_the_flat_input_targets_equal_the_vectorised_ones() -> None:
    rng = np.random.default_rng(12)
    ff = InputFeedForward(P.driveline_params(), P.mpc)
    for plan in _random_plans(rng, 100):
        times = plan.start_time_s + float(rng.uniform(-0.1, 3.0)) + P.dt_s * np.arange(10)
        load = float(rng.uniform(-50.0, 400.0))
        flat = ff.targets_flat(plan.samples(times.tolist()), load)
        assert flat == _bits(ff.targets(plan, times, load).reshape(-1))


@pytest.mark.parametrize("bad", [None, "nan_x0", "nan_bound"])
def test_solve_data_equals_solve_on_the_same_values(bad: str | None) -> None:
    rng = np.random.default_rng(13)
    a, b = LaunchMpc(P.driveline_params(), P.mpc), LaunchMpc(P.driveline_params(), P.mpc)
    for _ in range(30):
        x0 = [float(rng.uniform(70.0, 300.0)), float(rng.uniform(0.0, 15.0))]
        u_prev = (float(rng.uniform(0.0, 150.0)), float(rng.uniform(0.0, 150.0)))
        load = float(rng.uniform(0.0, 300.0))
        ref = rng.uniform(0.0, 20.0, size=(10, 2)) + [100.0, 0.0]
        target = rng.uniform(0.0, 150.0, size=(10, 2))
        bounds = (u_prev[0] - 15.0, u_prev[0] + 10.0)
        if bad == "nan_x0":
            x0[1] = math.nan
        elif bad == "nan_bound":
            bounds = (math.nan, bounds[1])
        sol_a = a.solve(x0, u_prev, load, ref, target, first_engine_bounds_nm=bounds)
        data = b.data_of(x0, u_prev, load, ref.reshape(-1).tolist(), target.reshape(-1).tolist())
        sol_b = b.solve_data(data, *bounds)
        assert sol_a.status == sol_b.status and sol_a.iterations == sol_b.iterations
        assert sol_a.engine_torque_nm == sol_b.engine_torque_nm
        assert sol_a.clutch_torque_nm == sol_b.clutch_torque_nm
        assert np.array_equal(sol_a.planned_inputs, sol_b.planned_inputs)
        assert np.array_equal(sol_a.predicted_outputs, sol_b.predicted_outputs, equal_nan=True)
        assert sol_a.osqp_status == sol_b.osqp_status
        assert (sol_a.slack == sol_b.slack) or (math.isnan(sol_a.slack) and math.isnan(sol_b.slack))
    with pytest.raises(ValueError, match="data_of"):
        b.data_of(x0, u_prev, load, [0.0] * 19, [0.0] * 20)


def test_check_inputs_with_the_debounces_finiteness_equals_a_fresh_check() -> None:
    """`check_inputs(x, InputDebounce.finite_of(x))` classifies as `check_inputs(x)` does, on
    random mixes of valid, lost and non-finite inputs; finite_of is None for other inputs."""
    import dataclasses

    from firmware_sim.tcu.input_check import InputDebounce, check_inputs
    from firmware_sim.tcu.io import TcuInputs

    rng = np.random.default_rng(14)
    debounce = InputDebounce(3)
    names = [f.name for f in dataclasses.fields(TcuInputs)]
    seen_shared = 0
    for _ in range(2000):
        values = {n: float(rng.uniform(0.0, 100.0)) for n in names[:11]}
        for n in rng.choice(names[:11], size=int(rng.integers(0, 3))):
            values[n] = float(rng.choice([math.nan, math.inf]))
        flags = {n: bool(rng.random() > 0.1) for n in names[12:]}
        x = TcuInputs(**values, launch_request=True, **flags)
        y = debounce.step(x)
        finite = debounce.finite_of(y)
        seen_shared += finite is not None
        assert check_inputs(y, finite) == check_inputs(y)
        other = dataclasses.replace(y)
        assert debounce.finite_of(other) is None
    assert seen_shared > 500
