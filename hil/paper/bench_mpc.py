"""Benchmark helpers for the TCU's launch MPC (used by `hil bench`; no CLI here).

Three solvers on the same sequence of QPs (the dense QP of `firmware_sim.tcu.mpc.build_qp`):
  mpc_osqp   the firmware's `LaunchMpc.solve` (OSQP, built once, vector updates, warm start);
             the wall time of `solve` (time.perf_counter_ns around it: the data checks,
             the vector update and the OSQP solve);
  mpc_exact  daqp, an exact dense dual active-set solver (dev-only dependency), one
             `daqp.solve` call per QP;
  mpc_cvxpy  a parametrised cvxpy problem built once (DPP), re-solved per QP with Clarabel
             (dev-only dependency); parameter assignment + solve.
Each reports {"median_us", "p99_us"}; `mpc_max_first_move_error_nm` is the largest
|first move OSQP - first move exact| over the sequence (fallback steps are counted apart).

The sequence comes from two closed-loop launches on the discretised model (9) driven by the
exact solution (so it does not depend on the solver under test): a flat launch from idle with
the phase weights SLIP -> LOCKUP (kept after the lock-up: the TCU has no other MPC phase), and a
hard launch (uphill load, aggressive wheel-speed reference) in which the soft engine-speed bound
(13) is active.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from firmware_sim.tcu.driveline_model import DrivelineParams
from firmware_sim.tcu.mpc import (
    DenseQp,
    LaunchMpc,
    MpcParams,
    MpcPhase,
    MpcProblem,
    MpcWeights,
    default_weights,
)

__all__ = [
    "MpcStepData",
    "launch_qp_sequence",
    "build_qps",
    "qp_hard_row_count",
    "run_mpc_bench",
    "solve_exact",
    "summarize_us",
    "time_cvxpy",
    "time_exact",
    "time_osqp",
]

IDLE_SPEED_RAD_S = 83.8
MpcStepData = MpcProblem  # the data of one MPC step


def solve_exact(qp: DenseQp) -> tuple[np.ndarray, int, np.ndarray]:
    """Solve the dense QP exactly with daqp: (z, exitflag (1 = optimal), multipliers).

    The multipliers follow daqp's convention: H z + f + A' lam = 0, lam > 0 at an active upper
    bound and lam < 0 at an active lower bound.
    """
    import daqp  # dev-only dependency

    args = _daqp_args(qp)
    z, _, exitflag, info = daqp.solve(*args)
    return np.asarray(z, dtype=float), int(exitflag), np.asarray(info["lam"], dtype=float)


def qp_hard_row_count(qp: DenseQp) -> int:
    """Rows of A before the soft-bound rows: the simple bounds and the engine-torque rate rows."""
    return qp.n_simple_bounds + qp.plan_matrix.shape[0] // 2


def _daqp_args(qp: DenseQp) -> tuple[np.ndarray, ...]:
    n_b = qp.n_simple_bounds
    return (
        np.ascontiguousarray(qp.hessian),
        np.ascontiguousarray(qp.gradient),
        np.ascontiguousarray(qp.constraint_matrix[n_b:]),
        np.ascontiguousarray(qp.upper),
        np.ascontiguousarray(qp.lower),
        np.zeros(qp.upper.size, dtype=np.int32),
    )


def _simulate_launch(
    driveline: DrivelineParams,
    params: MpcParams,
    *,
    n_steps: int,
    load_torque_nm: float,
    lockup_time_s: float,
    engine_ref_rad_s: float,
    slip_weights: MpcWeights,
    noise_rad_s: float,
    rng: np.random.Generator,
) -> list[MpcStepData]:
    """Closed loop of the exact MPC on the linear model (9); phases switch on the slip speed."""
    mpc = LaunchMpc(driveline, params, slip_weights)
    a_d, b_d = mpc.discrete_model
    ratio = driveline.total_ratio
    x = np.array([IDLE_SPEED_RAD_S, 0.0])
    u = np.array([10.0, 0.0])
    phase = MpcPhase.SLIP
    steps: list[MpcStepData] = []
    for k in range(n_steps):
        slip = x[0] - ratio * x[1]
        if phase is MpcPhase.SLIP and slip < 15.0:
            phase = MpcPhase.LOCKUP
        weights = slip_weights if phase is MpcPhase.SLIP else default_weights(phase)
        w_w_lock = engine_ref_rad_s / ratio
        t_s = k * params.dt_s
        if phase is MpcPhase.SLIP:
            ramp = 1.0 if lockup_time_s <= 0.0 else min(1.0, t_s / lockup_time_s)
            ref = (engine_ref_rad_s, w_w_lock * ramp)
        else:
            ref = (engine_ref_rad_s, w_w_lock)
        x_meas = x + rng.normal(0.0, noise_rad_s, size=2)
        step = MpcStepData(
            weights=weights,
            x0_rad_s=(float(x_meas[0]), float(x_meas[1])),
            u_prev_nm=(float(u[0]), float(u[1])),
            load_torque_nm=load_torque_nm,
            reference_rad_s=(float(ref[0]), float(ref[1])),
            starts_launch=k == 0,
        )
        steps.append(step)
        mpc.set_weights(weights)
        qp = mpc.build_qp(step.x0_rad_s, step.u_prev_nm, load_torque_nm, step.reference_rad_s)
        z, flag, _ = solve_exact(qp)
        if flag != 1:
            raise RuntimeError(f"daqp failed (exitflag {flag}) at step {k} of the launch")
        u = qp.first_move_nm(z)
        x = a_d @ x + b_d @ np.array([u[0], u[1], load_torque_nm])
    return steps


def launch_qp_sequence(
    n_steps_per_launch: int = 300,
    seed: int = 0,
    driveline: DrivelineParams | None = None,
    params: MpcParams | None = None,
) -> list[MpcStepData]:
    """The benchmark's sequence of MPC steps: a flat and a hard launch (see the module doc)."""
    if n_steps_per_launch < 1:
        raise ValueError(f"n_steps_per_launch must be >= 1, got {n_steps_per_launch!r}")
    driveline = driveline if driveline is not None else DrivelineParams.from_vehicle()
    params = params if params is not None else MpcParams()
    rng = np.random.default_rng(seed)
    flat = _simulate_launch(
        driveline,
        params,
        n_steps=n_steps_per_launch,
        load_torque_nm=51.2,  # rolling resistance m g R_w f
        lockup_time_s=1.2,
        engine_ref_rad_s=110.0,
        slip_weights=default_weights(MpcPhase.SLIP),
        noise_rad_s=0.05,
        rng=rng,
    )
    hard = _simulate_launch(
        driveline,
        params,
        n_steps=n_steps_per_launch,
        load_torque_nm=300.0,  # steep uphill start
        lockup_time_s=0.0,  # wheel-speed reference steps to the lock-up speed
        engine_ref_rad_s=IDLE_SPEED_RAD_S,
        slip_weights=MpcWeights(output=(0.1, 10.0)),
        noise_rad_s=0.05,
        rng=rng,
    )
    return flat + hard


def summarize_us(times_us: Sequence[float]) -> dict[str, float]:
    """{"median_us", "p99_us", "n"} of a list of durations in microseconds (n: how many timed)."""
    arr = np.asarray(times_us, dtype=float)
    if arr.size == 0:
        raise ValueError("times_us must not be empty")
    return {
        "median_us": float(np.median(arr)),
        "p99_us": float(np.quantile(arr, 0.99)),
        "n": int(arr.size),
    }


def build_qps(
    steps: Sequence[MpcStepData], driveline: DrivelineParams, params: MpcParams
) -> list[DenseQp]:
    mpc = LaunchMpc(driveline, params)
    qps = []
    for s in steps:
        mpc.set_weights(s.weights)
        qps.append(
            mpc.build_qp(
                s.x0_rad_s,
                s.u_prev_nm,
                s.load_torque_nm,
                s.reference_rad_s,
                s.u_target_nm,
                first_engine_bounds_nm=s.first_engine_bounds_nm,
            )
        )
    return qps


def time_osqp(
    steps: Sequence[MpcStepData],
    driveline: DrivelineParams | None = None,
    params: MpcParams | None = None,
) -> tuple[list[float], np.ndarray, list[bool]]:
    """Run the firmware MPC over the sequence: (solve times us, first moves (N, 2), fallback).

    One controller for the whole sequence, reset at the start of each launch.
    """
    mpc = LaunchMpc(driveline or DrivelineParams.from_vehicle(), params or MpcParams())
    times, moves, fallback = [], [], []
    for s in steps:
        if s.starts_launch:
            mpc.reset()
        mpc.set_weights(s.weights)
        t0 = time.perf_counter_ns()
        sol = mpc.solve(
            s.x0_rad_s,
            s.u_prev_nm,
            s.load_torque_nm,
            s.reference_rad_s,
            s.u_target_nm,
            first_engine_bounds_nm=s.first_engine_bounds_nm,
        )
        times.append((time.perf_counter_ns() - t0) / 1000.0)
        moves.append((sol.engine_torque_nm, sol.clutch_torque_nm))
        fallback.append(sol.fallback)
    return times, np.asarray(moves, dtype=float), fallback


def time_exact(qps: Sequence[DenseQp]) -> tuple[list[float], np.ndarray]:
    """daqp on each QP: (solve times us, first moves (N, 2)). Raises if daqp fails."""
    import daqp  # dev-only dependency

    times, moves = [], []
    for i, qp in enumerate(qps):
        args = _daqp_args(qp)
        t0 = time.perf_counter_ns()
        z, _, exitflag, _ = daqp.solve(*args)
        times.append((time.perf_counter_ns() - t0) / 1000.0)
        if exitflag != 1:
            raise RuntimeError(f"daqp failed on QP {i} (exitflag {exitflag})")
        moves.append(qp.first_move_nm(np.asarray(z)))
    return times, np.asarray(moves, dtype=float)


CLARABEL_TIGHT = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


def time_cvxpy(
    qps: Sequence[DenseQp],
    solver: str = "CLARABEL",
    solver_options: dict[str, float] | None = None,
) -> tuple[list[float], np.ndarray]:
    """A parametrised cvxpy problem, built once and re-solved per QP: (times us, first moves).

    minimise 0.5 |R z + c|^2 s.t. A z >= l, A z <= u on the finite rows, with H = R'R
    (Cholesky) and c = R^-T f, so the optimum is that of 0.5 z'Hz + f'z. R, c, l, u are
    parameters (DPP), so cvxpy canonicalises once. solver_options default to CLARABEL_TIGHT
    for Clarabel (its default tolerances miss the first move by ~0.01 Nm on the stiffest QPs).
    """
    if solver_options is None:
        solver_options = CLARABEL_TIGHT if solver == "CLARABEL" else {}
    import cvxpy as cp  # dev-only dependency

    if not qps:
        raise ValueError("qps must not be empty")
    first = qps[0]
    n = first.hessian.shape[0]
    a_mat = first.constraint_matrix
    lo_rows = np.flatnonzero(np.isfinite(first.lower))
    hi_rows = np.flatnonzero(np.isfinite(first.upper))
    z = cp.Variable(n)
    r_par = cp.Parameter((n, n))
    c_par = cp.Parameter(n)
    l_par = cp.Parameter(lo_rows.size)
    u_par = cp.Parameter(hi_rows.size)
    problem = cp.Problem(
        cp.Minimize(0.5 * cp.sum_squares(r_par @ z + c_par)),
        [a_mat[lo_rows] @ z >= l_par, a_mat[hi_rows] @ z <= u_par],
    )
    times, moves = [], []
    for i, qp in enumerate(qps):
        if not (
            np.array_equal(qp.constraint_matrix, a_mat)
            and np.array_equal(np.flatnonzero(np.isfinite(qp.lower)), lo_rows)
            and np.array_equal(np.flatnonzero(np.isfinite(qp.upper)), hi_rows)
        ):
            raise ValueError(f"QP {i} has a different constraint structure than QP 0")
        r_mat = np.linalg.cholesky(qp.hessian).T
        c_vec = np.linalg.solve(r_mat.T, qp.gradient)
        t0 = time.perf_counter_ns()
        r_par.value = r_mat
        c_par.value = c_vec
        l_par.value = qp.lower[lo_rows]
        u_par.value = qp.upper[hi_rows]
        problem.solve(solver=solver, **solver_options)
        times.append((time.perf_counter_ns() - t0) / 1000.0)
        if problem.status != cp.OPTIMAL or z.value is None:
            raise RuntimeError(f"cvxpy ({solver}) failed on QP {i}: {problem.status}")
        moves.append(qp.first_move_nm(z.value))
    return times, np.asarray(moves, dtype=float)


def run_mpc_bench(
    n_steps_per_launch: int = 300,
    seed: int = 0,
    driveline: DrivelineParams | None = None,
    params: MpcParams | None = None,
    cvxpy_solver: str = "CLARABEL",
) -> dict[str, object]:
    """Time OSQP, daqp and cvxpy on the same QP sequence and compare first moves.

    Returns {"mpc_osqp": {median_us, p99_us}, "mpc_exact": {...}, "mpc_cvxpy": {...},
    "mpc_max_first_move_error_nm": float (OSQP vs exact, non-fallback steps),
    "mpc_cvxpy_max_first_move_error_nm": float, "mpc_osqp_fallbacks": int,
    "mpc_qp_count": int, "mpc_soft_active_count": int (steps with an active soft-bound row in
    the exact solution)}.
    """
    driveline = driveline if driveline is not None else DrivelineParams.from_vehicle()
    params = params if params is not None else MpcParams()
    steps = launch_qp_sequence(n_steps_per_launch, seed, driveline, params)
    qps = build_qps(steps, driveline, params)
    t_osqp, u_osqp, fallback = time_osqp(steps, driveline, params)
    t_exact, u_exact = time_exact(qps)
    t_cvxpy, u_cvxpy = time_cvxpy(qps, cvxpy_solver)
    ok = ~np.asarray(fallback, dtype=bool)
    err = np.max(np.abs(u_osqp - u_exact), axis=1)
    n_hard = qp_hard_row_count(qps[0])
    soft = sum(1 for qp in qps if np.any(solve_exact(qp)[2][n_hard:] != 0.0))
    return {
        "mpc_osqp": summarize_us(t_osqp),
        "mpc_exact": summarize_us(t_exact),
        "mpc_cvxpy": summarize_us(t_cvxpy),
        "mpc_max_first_move_error_nm": float(np.max(err[ok])) if ok.any() else float("nan"),
        "mpc_cvxpy_max_first_move_error_nm": float(np.max(np.abs(u_cvxpy - u_exact))),
        "mpc_osqp_fallbacks": int(np.count_nonzero(~ok)),
        "mpc_qp_count": len(qps),
        "mpc_soft_active_count": soft,
    }
