"""Tests of the TCU's launch MPC (9)-(15) and its driveline model (4)-(7).

The exact reference is daqp (a dense dual active-set solver, dev-only), itself checked against
the KKT conditions of the QP; the QP is checked against a direct step-by-step evaluation of
the model (9) and the cost (15).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from firmware_sim.tcu.driveline_model import DrivelineParams, discretize
from firmware_sim.tcu.mpc import (
    LaunchMpc,
    MpcParams,
    MpcPhase,
    MpcWeights,
    QpStatus,
    build_qp,
    default_weights,
)
from hil.paper.bench_mpc import qp_hard_row_count, run_mpc_bench, solve_exact

FIRST_MOVE_TOL_NM = 0.01  # the accuracy requirement
# Small weights on everything (not a TCU phase: a third weight set for the random cases).
SMALL_WEIGHTS = MpcWeights(output=(0.1, 0.1), input=(0.0, 0.0), input_rate=(0.1, 0.1))
WEIGHT_SETS = (default_weights(MpcPhase.SLIP), default_weights(MpcPhase.LOCKUP), SMALL_WEIGHTS)
RATIO = 3.8 * 3.9
IDLE_RAD_S = 83.8


@pytest.fixture(scope="module")
def driveline() -> DrivelineParams:
    return DrivelineParams.from_vehicle()


def assert_hard_constraints(prm: MpcParams, u_prev, te: float, tfc: float, context: str) -> None:
    assert prm.engine_torque_min_nm <= te <= prm.engine_torque_max_nm, f"{context}: T_e={te}"
    assert prm.clutch_torque_min_nm <= tfc <= prm.clutch_torque_max_nm, f"{context}: T_fc={tfc}"
    rate = abs(te - u_prev[0])
    assert rate <= prm.engine_torque_rate_max_nm_per_step + 1e-9, (
        f"{context}: |T_e - T_e_prev| = {rate} Nm per step (u_prev={u_prev}, T_e={te})"
    )


# --------------------------------------------------------------------------------------------
# Driveline model (4)-(7) and its discretisation (9)
# --------------------------------------------------------------------------------------------


def test_vehicle_inertia_by_eq7() -> None:
    j_w = 3.6 + 1450.0 * 0.30**2
    expected = j_w + 0.05 + 0.02 * 3.9**2 + (0.002 + 0.01) * (3.8 * 3.9) ** 2
    assert DrivelineParams.from_vehicle().j_v_kg_m2 == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(137.09, abs=0.01)
    assert DrivelineParams().j_v_kg_m2 == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("b_e", [0.03, 0.0])
def test_discretize_matches_closed_form_zoh(b_e: float) -> None:
    p = DrivelineParams.from_vehicle(b_e_nm_s_rad=b_e)
    dt = 0.01
    a_d, b_d = discretize(p, dt)
    a_e = p.b_e_nm_s_rad / p.j_ef_kg_m2
    a_w = p.b_g_nm_s_rad * RATIO**2 / p.j_v_kg_m2
    # Decoupled first-order lags: x+ = e^(-a dt) x + (1 - e^(-a dt)) / (a J) * torque.
    gain_e = dt / p.j_ef_kg_m2 if a_e == 0.0 else -math.expm1(-a_e * dt) / (a_e * p.j_ef_kg_m2)
    gain_w = -math.expm1(-a_w * dt) / (a_w * p.j_v_kg_m2)
    expected_a = np.diag([math.exp(-a_e * dt), math.exp(-a_w * dt)])
    expected_b = np.array([[gain_e, -gain_e, 0.0], [0.0, RATIO * gain_w, -gain_w]])
    np.testing.assert_allclose(a_d, expected_a, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(b_d, expected_b, rtol=1e-10, atol=1e-15)


def test_discretize_matches_integration_of_eq4_eq5(driveline: DrivelineParams) -> None:
    p = driveline
    te, tfc, tw = 120.0, 90.0, 60.0

    def rhs(_t, x):  # (4)-(5) written out
        w_e, w_w = x
        dw_e = (te - p.b_e_nm_s_rad * w_e - tfc) / p.j_ef_kg_m2
        dw_w = (RATIO * tfc - p.b_g_nm_s_rad * RATIO**2 * w_w - tw) / p.j_v_kg_m2
        return [dw_e, dw_w]

    x0 = np.array([150.0, 4.0])
    sol = solve_ivp(rhs, (0.0, 0.01), x0, rtol=1e-12, atol=1e-12)
    a_d, b_d = discretize(p, 0.01)
    np.testing.assert_allclose(a_d @ x0 + b_d @ [te, tfc, tw], sol.y[:, -1], rtol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"j_ef_kg_m2": 0.0}, "j_ef_kg_m2"),
        ({"b_e_nm_s_rad": -0.1}, "b_e_nm_s_rad"),
        ({"j_v_kg_m2": float("nan")}, "j_v_kg_m2"),
        ({"r1": -3.8}, "r1"),
    ],
)
def test_driveline_params_reject_bad_values(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        DrivelineParams(**kwargs)


def test_discretize_rejects_bad_sample_time(driveline: DrivelineParams) -> None:
    with pytest.raises(ValueError, match="dt_s"):
        discretize(driveline, 0.0)


# --------------------------------------------------------------------------------------------
# The QP is (9)-(15)
# --------------------------------------------------------------------------------------------


def _direct_cost(driveline, prm, w: MpcWeights, x0, u_prev, load, ref, u_target, plan, eps):
    """(15) evaluated by simulating (9) step by step with the plan held after M moves."""
    a_d, b_d = discretize(driveline, prm.dt_s)
    x = np.asarray(x0, dtype=float)
    s_prev = x[0] - RATIO * x[1]
    s_refs = [r[0] - RATIO * r[1] for r in ref]
    # the reference's slip change per step; the first (s_ref_0 is not in the data) as the second
    ref_rates = [s_refs[1] - s_refs[0]] + [b - a for a, b in zip(s_refs, s_refs[1:], strict=False)]
    cost = 0.0
    prev_u = np.asarray(u_prev, dtype=float)
    for j in range(prm.prediction_horizon):
        u = plan[min(j, prm.control_horizon - 1)]
        cost += float(np.sum((np.asarray(w.input) * (u - u_target[j])) ** 2))
        if j < prm.control_horizon:
            cost += float(np.sum((np.asarray(w.input_rate) * (u - prev_u)) ** 2))
        prev_u = u
        x = a_d @ x + b_d @ np.array([u[0], u[1], load])
        cost += float(np.sum((np.asarray(w.output) * (x - ref[j])) ** 2))
        s = x[0] - RATIO * x[1]
        cost += (w.slip_speed * (s - s_refs[j])) ** 2
        cost += (w.slip_speed_rate * (s - s_prev - ref_rates[j])) ** 2
        s_prev = s
    return cost + prm.slack_weight * eps**2 + prm.slack_linear_weight * eps


def _direct_outputs(driveline, prm, x0, load, plan):
    a_d, b_d = discretize(driveline, prm.dt_s)
    x = np.asarray(x0, dtype=float)
    out = []
    for j in range(prm.prediction_horizon):
        u = plan[min(j, prm.control_horizon - 1)]
        x = a_d @ x + b_d @ np.array([u[0], u[1], load])
        out.append(x.copy())
    return np.array(out)


def test_qp_cost_is_eq15_on_the_model(driveline: DrivelineParams) -> None:
    rng = np.random.default_rng(1)
    prm = MpcParams()
    w = MpcWeights(
        output=(0.7, 2.0),
        input=(0.01, 0.02),
        input_rate=(0.1, 0.3),
        slip_speed=1.5,
        slip_speed_rate=4.0,
    )
    for trial in range(5):
        x0 = (rng.uniform(60, 300), rng.uniform(0, 20))
        u_prev = (rng.uniform(-73, 320), rng.uniform(0, 425))
        load = rng.uniform(0, 300)
        ref = rng.uniform([60, 0], [300, 20], size=(prm.prediction_horizon, 2))
        u_target = rng.uniform([0, 0], [300, 400], size=(prm.prediction_horizon, 2))
        qp = build_qp(driveline, prm, w, x0, u_prev, load, ref, u_target)
        z1, z2 = rng.uniform(-2, 4, size=(2, qp.hessian.shape[0]))

        def qp_cost(z, qp=qp):
            return 0.5 * z @ qp.hessian @ z + qp.gradient @ z

        def direct(z, qp=qp, x0=x0, u_prev=u_prev, load=load, ref=ref, u_target=u_target):
            eps = z[-1] * qp.slack_scale_rad_s
            return _direct_cost(
                driveline, prm, w, x0, u_prev, load, ref, u_target, qp.plan_nm(z), eps
            )

        # The QP drops the constant term: compare cost differences.
        d_qp = qp_cost(z1) - qp_cost(z2)
        d_direct = direct(z1) - direct(z2)
        assert d_qp == pytest.approx(d_direct, rel=1e-9, abs=1e-6), f"trial {trial}"


def test_qp_constraints_are_eq10_to_eq14_on_the_model(driveline: DrivelineParams) -> None:
    rng = np.random.default_rng(2)
    prm = MpcParams()
    p_h, m_h = prm.prediction_horizon, prm.control_horizon
    x0, u_prev, load = (90.0, 1.5), (40.0, 30.0), 80.0
    qp = build_qp(driveline, prm, default_weights(MpcPhase.SLIP), x0, u_prev, load, (100.0, 2.0))
    n = qp.n_simple_bounds
    rs = prm.soft_row_scale_s_rad
    for _ in range(5):
        z = rng.uniform(-1, 4, size=n)
        plan = qp.plan_nm(z)
        eps = z[-1] * qp.slack_scale_rad_s
        y = _direct_outputs(driveline, prm, x0, load, plan)
        az = qp.constraint_matrix @ z
        # Simple bounds (10)-(11) on every move, eps >= 0.
        np.testing.assert_allclose(
            az[:n] * prm.input_scale_nm,
            np.append(plan.ravel(), 0) + np.append(np.zeros(2 * m_h), eps * prm.input_scale_nm),
        )
        assert qp.lower[0] * prm.input_scale_nm == pytest.approx(prm.engine_torque_min_nm)
        assert qp.upper[1] * prm.input_scale_nm == pytest.approx(prm.clutch_torque_max_nm)
        # Rate (12): T_e(i) - T_e(i-1) within +-20 Nm, T_e(-1) = u_prev.
        rate = (az[n : n + m_h] - qp.lower[n : n + m_h]) * prm.input_scale_nm
        te = np.concatenate([[u_prev[0]], plan[:, 0]])
        np.testing.assert_allclose(rate, np.diff(te) + 20.0, atol=1e-9)
        # Soft (13)-(14): margins of the three blocks of P rows.
        r0 = n + m_h
        lo_we = (az[r0 : r0 + p_h] - qp.lower[r0 : r0 + p_h]) / rs
        hi_we = (qp.upper[r0 + p_h : r0 + 2 * p_h] - az[r0 + p_h : r0 + 2 * p_h]) / rs
        lo_wc = (az[r0 + 2 * p_h :] - qp.lower[r0 + 2 * p_h :]) / rs
        np.testing.assert_allclose(lo_we, y[:, 0] + eps - 60.0, atol=1e-8)
        np.testing.assert_allclose(hi_we, 600.0 + eps - y[:, 0], atol=1e-8)
        np.testing.assert_allclose(lo_wc, RATIO * y[:, 1] + eps - 0.0, atol=1e-8)
        assert np.all(np.isinf(qp.upper[r0 : r0 + p_h]))
        assert np.all(np.isinf(qp.lower[r0 + p_h : r0 + 2 * p_h]))


def _kkt_residuals(qp, z, lam):
    a_mat = qp.constraint_matrix
    az = a_mat @ z
    stat = np.max(np.abs(qp.hessian @ z + qp.gradient + a_mat.T @ lam))
    scale = 1.0 + np.max(np.abs(a_mat.T @ lam)) + np.max(np.abs(qp.gradient))
    primal = max(0.0, np.max(qp.lower - az), np.max(az - qp.upper))
    gap_lo = np.where(np.isfinite(qp.lower), az - qp.lower, np.inf)
    gap_hi = np.where(np.isfinite(qp.upper), qp.upper - az, np.inf)
    # lam < 0 only at an active lower bound, lam > 0 only at an active upper bound.
    comp = max(
        np.max(np.where(lam < 0, -lam * np.minimum(gap_lo, 1e30), 0.0)),
        np.max(np.where(lam > 0, lam * np.minimum(gap_hi, 1e30), 0.0)),
    )
    return stat / scale, primal, comp / scale


def _random_case(rng: np.random.Generator, kind: str):
    """Random but realistic MPC data; 'soft' cases pull the engine speed towards 60 rad/s."""
    if kind == "soft":
        weights = MpcWeights(output=(0.1, rng.uniform(3.0, 20.0)))
        x0 = (rng.uniform(60.0, 72.0), rng.uniform(0.0, 3.0))
        u_prev = (rng.uniform(0.0, 80.0), rng.uniform(150.0, 425.0))
        ref = (rng.uniform(60.0, 90.0), rng.uniform(5.0, 8.0))
        load = rng.uniform(50.0, 350.0)
    elif kind == "rate":
        weights = WEIGHT_SETS[int(rng.integers(3))]
        x0 = (rng.uniform(80.0, 200.0), rng.uniform(0.0, 10.0))
        u_prev = (rng.uniform(-73.0, 320.0), rng.uniform(0.0, 300.0))
        ref = (x0[0] + rng.choice([-1.0, 1.0]) * rng.uniform(40.0, 120.0), x0[1])
        load = rng.uniform(0.0, 200.0)
    else:
        weights = WEIGHT_SETS[int(rng.integers(3))]
        x0 = (rng.uniform(60.0, 400.0), rng.uniform(0.0, 30.0))
        u_prev = (rng.uniform(-73.0, 320.0), rng.uniform(0.0, 425.0))
        ref = (rng.uniform(70.0, 350.0), rng.uniform(0.0, 30.0))
        load = rng.uniform(0.0, 400.0)
    return weights, x0, u_prev, load, ref


def test_exact_reference_satisfies_kkt(driveline: DrivelineParams) -> None:
    rng = np.random.default_rng(3)
    mpc = LaunchMpc(driveline)
    for i in range(60):
        weights, x0, u_prev, load, ref = _random_case(rng, ("soft", "rate", "any")[i % 3])
        mpc.set_weights(weights)
        qp = mpc.build_qp(x0, u_prev, load, ref)
        z, flag, lam = solve_exact(qp)
        assert flag == 1, f"case {i}: daqp exitflag {flag}"
        stat, primal, comp = _kkt_residuals(qp, z, lam)
        assert stat < 1e-9 and primal < 1e-7 and comp < 1e-9, (
            f"case {i}: KKT residuals stationarity {stat}, primal {primal}, compl. {comp}"
        )


# --------------------------------------------------------------------------------------------
# OSQP against the exact reference
# --------------------------------------------------------------------------------------------


def test_first_move_matches_exact_on_random_states(driveline: DrivelineParams) -> None:
    rng = np.random.default_rng(4)
    prm = MpcParams()
    mpc = LaunchMpc(driveline, prm)
    n_cases = 240
    errors, fallbacks, soft_ok, rate_ok = [], [], 0, 0
    for i in range(n_cases):
        kind = ("soft", "rate", "any")[i % 3]
        weights, x0, u_prev, load, ref = _random_case(rng, kind)
        mpc.reset()  # unrelated states: cold start, as at the start of a launch
        mpc.set_weights(weights)
        qp = mpc.build_qp(x0, u_prev, load, ref)
        z, flag, lam = solve_exact(qp)
        assert flag == 1
        sol = mpc.solve(x0, u_prev, load, ref)
        assert_hard_constraints(prm, u_prev, sol.engine_torque_nm, sol.clutch_torque_nm, kind)
        if sol.fallback:
            assert sol.status is not QpStatus.OPTIMAL
            fallbacks.append((i, kind, sol.osqp_status))
            continue
        exact = qp.first_move_nm(z)
        err = float(np.max(np.abs(exact - [sol.engine_torque_nm, sol.clutch_torque_nm])))
        errors.append(err)
        assert err < FIRST_MOVE_TOL_NM, (
            f"case {i} ({kind}): OSQP first move ({sol.engine_torque_nm:.4f}, "
            f"{sol.clutch_torque_nm:.4f}) vs exact ({exact[0]:.4f}, {exact[1]:.4f}) Nm, "
            f"slack {sol.slack:.4g}, status {sol.osqp_status}"
        )
        soft_active = np.any(lam[qp_hard_row_count(qp) :] != 0.0)
        soft_ok += bool(soft_active and z[-1] * qp.slack_scale_rad_s > 1e-4)
        rate_ok += bool(abs(exact[0] - u_prev[0]) > prm.engine_torque_rate_max_nm_per_step - 1e-6)
    # Each category must really be exercised, and fallbacks must stay rare.
    assert soft_ok >= 60, f"only {soft_ok} solved cases with an active soft bound and slack > 0"
    assert rate_ok >= 100, f"only {rate_ok} solved cases with the rate limit active"
    assert len(fallbacks) <= 2, f"too many fallbacks: {fallbacks}"


def test_first_move_matches_exact_along_closed_loop_launches() -> None:
    """The benchmark's two launches (warm-started OSQP on an exact closed loop)."""
    result = run_mpc_bench(n_steps_per_launch=120, seed=1)
    assert result["mpc_qp_count"] == 240
    assert result["mpc_osqp_fallbacks"] == 0
    assert result["mpc_soft_active_count"] >= 5
    assert result["mpc_max_first_move_error_nm"] < FIRST_MOVE_TOL_NM
    assert result["mpc_cvxpy_max_first_move_error_nm"] < FIRST_MOVE_TOL_NM
    for key in ("mpc_osqp", "mpc_exact", "mpc_cvxpy"):
        stats = result[key]
        assert set(stats) == {"median_us", "p99_us", "n"}
        assert stats["n"] == result["mpc_qp_count"], key  # every QP timed once


def test_a_failed_polish_goes_on_to_the_tight_tolerances(driveline: DrivelineParams) -> None:
    """At standstill with the clutch torque at zero, a soft clutch-speed row and the slack
    bound are active together (a degenerate active set, as at the start of a launch): OSQP's
    polish fails. Stopping at the first stage's tolerance would miss the exact first move by
    ~0.01 Nm; the second stage goes on to osqp_tight_eps_* and lands within 1e-4 Nm."""
    weights = MpcWeights(output=(1.0, 15.0), input=(0.1, 0.3), input_rate=(0.1, 0.4))
    reference = np.column_stack([np.linspace(88.3, 99.6, 10), np.zeros(10)])
    target = np.column_stack([np.linspace(21.6, 31.1, 10), np.zeros(10)])
    args = ((86.7, 0.0), (24.3, 0.0), 0.0, reference, target)
    bounds = (18.9, 34.6)
    two_stage = MpcParams()
    one_stage = MpcParams(
        osqp_tight_eps_abs=two_stage.osqp_eps_abs, osqp_tight_eps_rel=two_stage.osqp_eps_rel
    )
    qp = LaunchMpc(driveline, two_stage, weights).build_qp(*args, first_engine_bounds_nm=bounds)
    z, flag, lam = solve_exact(qp)
    assert flag == 1 and lam[6] == 0.0 and lam[33] != 0.0  # soft w_c row, slack at zero
    exact = qp.first_move_nm(z)
    assert abs(exact[1]) < 1e-12  # the clutch torque at its bound
    errors, iterations = [], []
    for prm in (one_stage, two_stage):
        sol = LaunchMpc(driveline, prm, weights).solve(*args, first_engine_bounds_nm=bounds)
        assert sol.status is QpStatus.OPTIMAL and not sol.polished
        errors.append(np.max(np.abs(exact - [sol.engine_torque_nm, sol.clutch_torque_nm])))
        iterations.append(sol.iterations)
    assert errors[0] > 1e-3, "the first stage alone is already exact: no test of the second"
    assert errors[1] < 1e-4, f"second stage {errors[1]:.2e} Nm from the exact first move"
    assert iterations[1] > iterations[0]  # the first stage's iterations are counted too


def test_runs_are_reproducible(driveline: DrivelineParams) -> None:
    """Two controllers on the same data give bit-identical moves (lockstep golden traces)."""
    rng = np.random.default_rng(8)
    cases = [_random_case(rng, ("soft", "rate", "any")[i % 3]) for i in range(30)]
    runs = []
    for _ in range(2):
        mpc = LaunchMpc(driveline)
        moves = []
        for weights, x0, u_prev, load, ref in cases:
            mpc.set_weights(weights)
            sol = mpc.solve(x0, u_prev, load, ref)
            moves.append((sol.engine_torque_nm, sol.clutch_torque_nm, sol.iterations))
        runs.append(moves)
    assert runs[0] == runs[1]


def test_weight_switch_updates_the_same_controller(driveline: DrivelineParams) -> None:
    rng = np.random.default_rng(5)
    prm = MpcParams()
    switched = LaunchMpc(driveline, prm)
    schedule = [
        default_weights(MpcPhase.LOCKUP),
        SMALL_WEIGHTS,
        MpcWeights(output=(0.0, 3.0), input=(0.0, 0.05), input_rate=(0.2, 0.0)),
        default_weights(MpcPhase.SLIP),
    ]
    for k, weights in enumerate(schedule * 3):
        x0 = (rng.uniform(70, 200), rng.uniform(0, 10))
        u_prev = (rng.uniform(0, 200), rng.uniform(0, 300))
        ref = (rng.uniform(80, 200), rng.uniform(0, 12))
        switched.set_weights(weights)
        assert switched.weights == weights
        sol = switched.solve(x0, u_prev, 60.0, ref)
        fresh = LaunchMpc(driveline, prm, weights).solve(x0, u_prev, 60.0, ref)
        z, _, _ = solve_exact(build_qp(driveline, prm, weights, x0, u_prev, 60.0, ref))
        exact = build_qp(driveline, prm, weights, x0, u_prev, 60.0, ref).first_move_nm(z)
        assert not sol.fallback and not fresh.fallback, f"step {k}"
        got = np.array([sol.engine_torque_nm, sol.clutch_torque_nm])
        np.testing.assert_allclose(got, exact, atol=FIRST_MOVE_TOL_NM, err_msg=f"step {k}")
        np.testing.assert_allclose(
            got, [fresh.engine_torque_nm, fresh.clutch_torque_nm], atol=FIRST_MOVE_TOL_NM
        )


def test_reference_held_equals_full_trajectory(driveline: DrivelineParams) -> None:
    mpc = LaunchMpc(driveline)
    held = mpc.build_qp((90.0, 1.0), (30.0, 20.0), 50.0, (110.0, 3.0), u_target=(10.0, 5.0))
    full = mpc.build_qp(
        (90.0, 1.0),
        (30.0, 20.0),
        50.0,
        np.tile([110.0, 3.0], (10, 1)),
        u_target=np.tile([10.0, 5.0], (10, 1)),
    )
    np.testing.assert_array_equal(held.gradient, full.gradient)
    np.testing.assert_array_equal(held.lower, full.lower)
    np.testing.assert_array_equal(held.upper, full.upper)


def test_predicted_outputs_simulate_the_plan(driveline: DrivelineParams) -> None:
    prm = MpcParams()
    sol = LaunchMpc(driveline, prm).solve((90.0, 1.0), (30.0, 20.0), 50.0, (110.0, 3.0))
    assert sol.status is QpStatus.OPTIMAL and sol.iterations > 0
    assert sol.planned_inputs.shape == (3, 2) and sol.predicted_outputs.shape == (10, 2)
    np.testing.assert_allclose(sol.planned_inputs[0], [sol.engine_torque_nm, sol.clutch_torque_nm])
    expected = _direct_outputs(driveline, prm, (90.0, 1.0), 50.0, sol.planned_inputs)
    np.testing.assert_allclose(sol.predicted_outputs, expected, rtol=1e-12)


# --------------------------------------------------------------------------------------------
# Fallback
# --------------------------------------------------------------------------------------------


def test_iteration_limit_falls_back_to_held_input(driveline: DrivelineParams) -> None:
    prm = MpcParams(osqp_max_iter=1)
    mpc = LaunchMpc(driveline, prm)
    sol = mpc.solve((100.0, 1.0), (50.0, 20.0), 50.0, (140.0, 3.0))
    assert sol.status is QpStatus.INACCURATE_FALLBACK and sol.fallback
    assert "maximum iterations" in sol.osqp_status
    assert (sol.engine_torque_nm, sol.clutch_torque_nm) == (50.0, 20.0)
    # A previous input outside the bounds is projected onto the bounds and the rate window.
    sol = mpc.solve((100.0, 1.0), (335.0, 500.0), 50.0, (140.0, 3.0))
    assert sol.fallback
    assert (sol.engine_torque_nm, sol.clutch_torque_nm) == (320.0, 425.0)
    assert_hard_constraints(prm, (335.0, 500.0), 320.0, 425.0, "projected")
    assert sol.slack >= 0.0 and math.isfinite(sol.slack)


def test_infeasible_rate_window_falls_back_to_shifted_plan(driveline: DrivelineParams) -> None:
    prm = MpcParams()
    mpc = LaunchMpc(driveline, prm)
    good = mpc.solve((100.0, 1.0), (50.0, 20.0), 50.0, (140.0, 3.0))
    assert good.status is QpStatus.OPTIMAL
    plan = good.planned_inputs
    # T_e(k-1) = 400 Nm is more than one rate step above 320 Nm: no move meets (10) and (12).
    for k in (1, 2, 3):
        sol = mpc.solve((100.0, 1.0), (400.0, 20.0), 50.0, (140.0, 3.0))
        assert sol.status is QpStatus.INFEASIBLE_FALLBACK and sol.fallback, f"step {k}"
        assert sol.engine_torque_nm == 320.0  # the bound nearest to the previous torque
        assert sol.clutch_torque_nm == pytest.approx(plan[min(k, 2), 1])  # plan shifted, held
    # Back to feasible data, the controller recovers at once.
    sol = mpc.solve((100.0, 1.0), (300.0, 20.0), 50.0, (140.0, 3.0))
    assert sol.status is QpStatus.OPTIMAL
    assert_hard_constraints(prm, (300.0, 20.0), sol.engine_torque_nm, sol.clutch_torque_nm, "")


# --------------------------------------------------------------------------------------------
# Closed loop on the linear model (9)
# --------------------------------------------------------------------------------------------


def _closed_loop(driveline, prm, weights_of, ref_of, n_steps, load, u0=(10.0, 0.0)):
    mpc = LaunchMpc(driveline, prm)
    a_d, b_d = mpc.discrete_model
    x = np.array([IDLE_RAD_S, 0.0])
    u = np.array(u0)
    xs, sols = [x.copy()], []
    for k in range(n_steps):
        mpc.set_weights(weights_of(k, x))
        sol = mpc.solve(x, u, load, ref_of(k, x))
        assert_hard_constraints(prm, u, sol.engine_torque_nm, sol.clutch_torque_nm, f"step {k}")
        u = np.array([sol.engine_torque_nm, sol.clutch_torque_nm])
        x = a_d @ x + b_d @ np.array([u[0], u[1], load])
        xs.append(x.copy())
        sols.append(sol)
    return np.array(xs), sols


def test_closed_loop_launch_from_idle_to_lockup(driveline: DrivelineParams) -> None:
    prm = MpcParams()
    w_w_lock = 110.0 / RATIO

    def weights_of(_k, x):
        slip = x[0] - RATIO * x[1]
        return default_weights(MpcPhase.LOCKUP if slip < 15.0 else MpcPhase.SLIP)

    def ref_of(k, _x):
        return (110.0, min(w_w_lock, w_w_lock * k / 120.0))

    xs, sols = _closed_loop(driveline, prm, weights_of, ref_of, 250, load=51.2)
    assert not any(s.fallback for s in sols)
    assert xs[:, 0].min() >= 60.0, f"engine speed fell to {xs[:, 0].min():.3f} rad/s"
    slip = xs[:, 0] - RATIO * xs[:, 1]
    assert abs(slip[-1]) < 0.1, f"no lock-up: final slip {slip[-1]:.3f} rad/s"


def test_closed_loop_soft_bound_keeps_engine_above_stall(driveline: DrivelineParams) -> None:
    """An aggressive wheel-speed reference and a heavy load would stall the engine."""

    def weights_of(_k, _x):
        return MpcWeights(output=(0.1, 10.0))

    def ref_of(_k, _x):
        return (IDLE_RAD_S, 110.0 / RATIO)

    prm = MpcParams()
    xs, sols = _closed_loop(driveline, prm, weights_of, ref_of, 150, load=300.0)
    assert not any(s.fallback for s in sols[1:]), [s.status for s in sols if s.fallback]
    assert max(s.slack for s in sols) > 0.0, "soft bound never active: scenario too gentle"
    # Soft, so with rho_eps = 1e5 it may give way by a few thousandths of a rad/s.
    assert xs[:, 0].min() >= 60.0 - 0.01, f"engine speed fell to {xs[:, 0].min():.4f} rad/s"
    # Without the engine-speed bound the same controller pulls the engine far below 60 rad/s.
    free = MpcParams(engine_speed_min_rad_s=0.0)
    xs_free, _ = _closed_loop(driveline, free, weights_of, ref_of, 150, load=300.0)
    assert xs_free[:, 0].min() < 50.0, f"min engine speed {xs_free[:, 0].min():.2f} rad/s"


def _slip_rate_at_lockup(driveline, phase: MpcPhase) -> float:
    mpc = LaunchMpc(driveline, MpcParams(), default_weights(phase))
    a_d, b_d = mpc.discrete_model
    x, u, load = np.array([110.0, 95.0 / RATIO]), np.array([80.0, 75.0]), 51.2
    for _ in range(300):
        sol = mpc.solve(x, u, load, (110.0, 110.0 / RATIO))
        u = np.array([sol.engine_torque_nm, sol.clutch_torque_nm])
        x_next = a_d @ x + b_d @ np.array([u[0], u[1], load])
        slip, slip_next = x[0] - RATIO * x[1], x_next[0] - RATIO * x_next[1]
        if slip_next <= 0.0:  # the clutch would lock here
            return (slip_next - slip) / 0.01
        x = x_next
    raise AssertionError(f"{phase.name}: slip never reached zero (last {slip_next:.3f} rad/s)")


def test_lockup_weights_close_the_clutch_without_lurch(driveline: DrivelineParams) -> None:
    slip_rate_lockup = _slip_rate_at_lockup(driveline, MpcPhase.LOCKUP)
    slip_rate_slip = _slip_rate_at_lockup(driveline, MpcPhase.SLIP)
    assert abs(slip_rate_lockup) < 5.0, f"LOCKUP slip rate at lock {slip_rate_lockup:.2f} rad/s^2"
    assert abs(slip_rate_slip) > 10.0 * abs(slip_rate_lockup), (
        f"SLIP {slip_rate_slip:.2f} vs LOCKUP {slip_rate_lockup:.2f} rad/s^2 at lock-up"
    )


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (((90.0, 1.0, 3.0), (0.0, 0.0), 0.0, (90.0, 1.0)), "x0_rad_s"),
        (((90.0, 1.0), (0.0,), 0.0, (90.0, 1.0)), "u_prev_nm"),
        (((90.0, 1.0), (0.0, 0.0), "heavy", (90.0, 1.0)), "load_torque_nm"),
        (((90.0, 1.0), (0.0, 0.0), 0.0, np.zeros((5, 2))), "reference"),
    ],
)
def test_solve_rejects_wrongly_shaped_input(driveline: DrivelineParams, args, name: str) -> None:
    """A wrong shape or a non-number is a programming error: ValueError naming the argument."""
    with pytest.raises(ValueError, match=name):
        LaunchMpc(driveline).solve(*args)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (((float("nan"), 1.0), (10.0, 5.0), 0.0, (90.0, 1.0)), "x0_rad_s"),
        (((90.0, 1.0), (10.0, math.inf), 0.0, (90.0, 1.0)), "u_prev_nm"),
        (((90.0, 1.0), (10.0, 5.0), float("inf"), (90.0, 1.0)), "load_torque_nm"),
        (((90.0, 1.0), (10.0, 5.0), 0.0, (90.0, math.nan)), "reference"),
    ],
)
def test_non_finite_data_is_a_status_not_an_exception(
    driveline: DrivelineParams, args, name: str
) -> None:
    """Bad data on the hot path: no exception, status ERROR, a bounded fallback move; the dense
    QP of the same data (offline) refuses it naming the argument."""
    prm = MpcParams()
    mpc = LaunchMpc(driveline, prm)
    sol = mpc.solve(*args)
    assert sol.status is QpStatus.ERROR and sol.fallback and sol.iterations == 0
    assert name in sol.osqp_status
    u_prev = np.nan_to_num(np.asarray(args[1]), nan=0.0, posinf=0.0)
    assert_hard_constraints(prm, u_prev, sol.engine_torque_nm, sol.clutch_torque_nm, name)
    np.testing.assert_array_equal(sol.planned_inputs[0], u_prev)  # no plan yet: held input
    good = mpc.solve((90.0, 1.0), (10.0, 5.0), 0.0, (90.0, 1.0))
    assert good.status is QpStatus.OPTIMAL, "the controller works again on finite data"
    with pytest.raises(ValueError, match=f"{name} must be finite"):
        mpc.build_qp(*args)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"input": (0.0, 0.0), "input_rate": (0.0, 0.1)}, r"input_rate\[0\]"),
        ({"output": (-1.0, 1.0)}, "output"),
        ({"slip_speed": -2.0}, "slip_speed"),
    ],
)
def test_weights_reject_bad_values(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        MpcWeights(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"control_horizon": 11}, "control_horizon"),
        ({"slack_weight": 0.0}, "slack_weight"),
        ({"engine_torque_min_nm": 400.0}, "engine_torque_min_nm"),
        ({"osqp_max_iter": 0}, "osqp_max_iter"),
        ({"osqp_tight_eps_abs": 1e-3}, "osqp_tight_eps_abs"),
        ({"osqp_tight_eps_rel": 0.0}, "osqp_tight_eps_rel"),
        ({"osqp_alpha": 2.0}, "osqp_alpha"),
    ],
)
def test_params_reject_bad_values(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        MpcParams(**kwargs)


@pytest.mark.parametrize("dt", [0.001, 0.01, 0.05])
def test_discretize_is_scipys_zero_order_hold_bit_for_bit(driveline: DrivelineParams, dt) -> None:
    """The model (9) without importing scipy.signal: the same bits as its cont2discrete."""
    import scipy.signal

    from firmware_sim.tcu.driveline_model import continuous_matrices

    a_c, b_c = continuous_matrices(driveline)
    a_ref, b_ref, _, _, _ = scipy.signal.cont2discrete(
        (a_c, b_c, np.eye(2), np.zeros((2, 3))), dt, method="zoh"
    )
    a_d, b_d = discretize(driveline, dt)
    assert np.array_equal(a_d, a_ref) and np.array_equal(b_d, b_ref)
