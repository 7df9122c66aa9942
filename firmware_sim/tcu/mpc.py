"""Constrained launch MPC of the paper, equations (9)-(15), solved with OSQP.

Model: the ZOH discretisation (9) of the slip-phase driveline (4)-(5) at 0.01 s, states and
outputs y = x = [w_e, w_w], manipulated inputs [T_e, T_fc], measured disturbance T_w (held
over the horizon, like the reference: the MATLAB MPC Toolbox defaults the paper used).

Horizons: prediction P = 10, control M = 3; the input after the third move is held
(u_3 = ... = u_{P-1} = u_2, i.e. the input increments after the control horizon are zero).

Constraints:
  hard (10)-(12): T_e in [T_e_min, T_e_max], T_fc in [T_fc_min, T_fc_max] on every move and
      |T_e(k) - T_e(k-1)| <= 20 Nm per step (the paper writes Nm/s but means per step);
  soft (13)-(14): 60 <= w_e <= 600 rad/s and w_c = r1 rd w_w >= 0 on the predicted outputs
      y(1..P), relaxed by one slack eps >= 0 (rad/s). All three soft bounds have an equal
      concern for relaxation of 1 rad/s (MATLAB's default ECR value 1 for outputs at scale
      factor 1): w_e >= 60 - eps, w_e <= 600 + eps, w_c >= 0 - eps.

Cost (15), with held reference r and target u_target:
  J = sum_{j=1..P} |W_y (y_j - r_j)|^2 + sum_{i=0..P-1} |W_u (u_i - u_target_i)|^2
      + sum_{i=0..M-1} |W_du du_i|^2 + rho_eps eps^2 (+ a tiny linear slack cost, see MpcParams)
plus two optional terms for the lock-up phase (this project's addition, zero by default):
  + sum_j w_slip^2 (s_j - s_ref_j)^2 + sum_j w_slip_rate^2 (s_j - s_{j-1})^2
with the slip speed s = w_e - r1 rd w_w (s_ref from the reference), so the lock-up can ask for the
slip speed and its rate to reach zero together (no lurch). Weights change with the phase but the
controller is one QP, built once: changing weights only rewrites OSQP's P values (fixed
sparsity), each step updates only the vectors q, l, u, and OSQP is warm-started.

Decision vector (also what `build_qp` returns, so an exact dense solver can solve the very same
QP): z = [T_e(0), T_fc(0), T_e(1), T_fc(1), T_e(2), T_fc(2)] / input_scale_nm, eps / slack_scale.

Accuracy. With rho_eps = 1e5 the QP is stiff: when a soft bound is active its multiplier is
~1e6 times the tracking gradients, and OSQP at its default eps of 1e-3 misses the exact first
move by tens of Nm. Here: torques in units of 100 Nm, soft-bound rows in units of 10 rad/s,
eps_abs = eps_rel = 1e-7, polishing on (a tiny linear slack cost keeps it from being skipped),
and a single Ruiz scaling pass (measured: fewer iterations and fewer iteration-limit failures
than OSQP's default 10 passes on this QP). The first move then agrees with an exact dense
active-set solution to ~1e-4 Nm or better, soft bounds active or not. An OSQP outcome other
than "solved" is a flagged fallback (see `LaunchMpc`).
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from firmware_sim._checks import (
    require_count,
    require_finite,
    require_non_negative,
    require_positive,
)
from firmware_sim.tcu.driveline_model import DrivelineParams, discretize

__all__ = [
    "DenseQp",
    "LaunchMpc",
    "MpcParams",
    "MpcPhase",
    "MpcSolution",
    "MpcWeights",
    "QpStatus",
    "build_qp",
    "default_weights",
]

N_INPUTS = 2  # manipulated: T_e, T_fc

_OSQP_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_OSQP_INFEASIBLE = {
    int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE),
    int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE),
    int(osqp.SolverStatus.OSQP_DUAL_INFEASIBLE),
    int(osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE),
}
_OSQP_INACCURATE = {
    int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
    int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED),
    int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED),
}
_OSQP_POLISH_SUCCESS = 1


def _finite(name: str, value: float) -> float:
    # A per-step input (the measured load): any real number, converted to a float.
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


def _pair(name: str, value: Sequence[float], *, non_negative: bool = False) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be two finite numbers, got {value!r}")
    if non_negative and np.any(arr < 0.0):
        raise ValueError(f"{name} must be non-negative, got {value!r}")
    return float(arr[0]), float(arr[1])


# --------------------------------------------------------------------------------------------
# Parameters, weights, results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MpcParams:
    """Horizons, constraints (10)-(14), slack weight and solver settings.

    Torques in Nm, speeds in rad/s, the engine-torque rate limit in Nm per sample step.
    slack_linear_weight: a small linear cost on eps (per rad/s), this project's addition: it
    keeps eps >= 0 strictly active whenever no soft bound is, so OSQP's polish always has an
    active set (otherwise it skips and prints to stdout); it lowers an active slack by only
    slack_linear_weight / (2 slack_weight) = 5e-6 rad/s.
    input_scale_nm and slack_scale_rad_s scale the decision variables (z = u / input_scale,
    z_eps = eps / slack_scale) and soft_row_scale_s_rad scales the soft-bound rows (rad/s);
    they change the conditioning, not the optimum.
    osqp_*: OSQP settings (see the module doc for the choices); osqp_time_limit_s = 0
    disables the time limit and the fixed osqp_adaptive_rho_interval replaces OSQP's
    timing-based choice, so runs are reproducible. osqp_max_iter bounds the worst case
    (about 1-2 us per iteration here).
    """

    dt_s: float = 0.01
    prediction_horizon: int = 10
    control_horizon: int = 3
    engine_torque_min_nm: float = -73.0
    engine_torque_max_nm: float = 320.0
    clutch_torque_min_nm: float = 0.0
    clutch_torque_max_nm: float = 425.0
    engine_torque_rate_max_nm_per_step: float = 20.0
    engine_speed_min_rad_s: float = 60.0
    engine_speed_max_rad_s: float = 600.0
    clutch_speed_min_rad_s: float = 0.0
    slack_weight: float = 1e5
    slack_linear_weight: float = 1.0
    input_scale_nm: float = 100.0
    slack_scale_rad_s: float = 1.0
    soft_row_scale_s_rad: float = 0.1
    osqp_rho: float = 0.1
    osqp_eps_abs: float = 1e-7
    osqp_eps_rel: float = 1e-7
    osqp_max_iter: int = 4000
    osqp_polish: bool = True
    osqp_polish_refine_iter: int = 5
    osqp_check_termination: int = 10
    osqp_adaptive_rho_interval: int = 50
    osqp_scaling: int = 1
    osqp_time_limit_s: float = 0.0

    def __post_init__(self) -> None:
        positive = (
            "dt_s",
            "engine_torque_rate_max_nm_per_step",
            "slack_weight",
            "input_scale_nm",
            "slack_scale_rad_s",
            "soft_row_scale_s_rad",
            "osqp_rho",
            "osqp_eps_abs",
            "osqp_eps_rel",
        )
        for name in positive:
            require_positive(name, getattr(self, name))
        for name in (
            "engine_torque_min_nm",
            "engine_torque_max_nm",
            "clutch_torque_min_nm",
            "clutch_torque_max_nm",
            "engine_speed_min_rad_s",
            "engine_speed_max_rad_s",
            "clutch_speed_min_rad_s",
        ):
            require_finite(name, getattr(self, name))
        require_non_negative("slack_linear_weight", self.slack_linear_weight)
        require_non_negative("osqp_time_limit_s", self.osqp_time_limit_s)
        for name in (
            "prediction_horizon",
            "control_horizon",
            "osqp_max_iter",
            "osqp_check_termination",
            "osqp_adaptive_rho_interval",
        ):
            require_count(name, getattr(self, name), 1)
        for name in ("osqp_polish_refine_iter", "osqp_scaling"):
            require_count(name, getattr(self, name), 0)
        if self.control_horizon > self.prediction_horizon:
            raise ValueError(
                f"control_horizon ({self.control_horizon}) must not exceed "
                f"prediction_horizon ({self.prediction_horizon})"
            )
        if self.engine_torque_min_nm >= self.engine_torque_max_nm:
            raise ValueError(
                f"engine_torque_min_nm ({self.engine_torque_min_nm}) must be below "
                f"engine_torque_max_nm ({self.engine_torque_max_nm})"
            )
        if self.clutch_torque_min_nm >= self.clutch_torque_max_nm:
            raise ValueError(
                f"clutch_torque_min_nm ({self.clutch_torque_min_nm}) must be below "
                f"clutch_torque_max_nm ({self.clutch_torque_max_nm})"
            )
        if self.engine_speed_min_rad_s >= self.engine_speed_max_rad_s:
            raise ValueError(
                f"engine_speed_min_rad_s ({self.engine_speed_min_rad_s}) must be below "
                f"engine_speed_max_rad_s ({self.engine_speed_max_rad_s})"
            )


@dataclass(frozen=True)
class MpcWeights:
    """Weights of the cost (15) (the diagonals of W_y, W_u, W_du; they enter squared).

    output: (w_e, w_w) in 1/(rad/s) on y_j - r_j.
    input: (T_e, T_fc) in 1/Nm on u_i - u_target_i.
    input_rate: (T_e, T_fc) in 1/Nm on du_i = u_i - u_{i-1}.
    slip_speed: 1/(rad/s) on the slip-speed error (w_e - r1 rd w_w) - (r_e - r1 rd r_w).
    slip_speed_rate: 1/(rad/s) on the slip-speed change per step s_j - s_{j-1}.
    MATLAB MPC Toolbox defaults (what the paper used): output 1, input 0, input rate 0.1.
    Every input needs a positive input or input-rate weight (keeps the QP strictly convex).
    """

    output: tuple[float, float] = (1.0, 1.0)
    input: tuple[float, float] = (0.0, 0.0)
    input_rate: tuple[float, float] = (0.1, 0.1)
    slip_speed: float = 0.0
    slip_speed_rate: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "output", _pair("output", self.output, non_negative=True))
        object.__setattr__(self, "input", _pair("input", self.input, non_negative=True))
        object.__setattr__(
            self, "input_rate", _pair("input_rate", self.input_rate, non_negative=True)
        )
        for name in ("slip_speed", "slip_speed_rate"):
            object.__setattr__(self, name, float(require_non_negative(name, getattr(self, name))))
        for i, label in enumerate(("engine torque", "clutch torque")):
            if self.input[i] <= 0.0 and self.input_rate[i] <= 0.0:
                raise ValueError(
                    f"input[{i}] or input_rate[{i}] ({label}) must be positive, got "
                    f"input={self.input!r}, input_rate={self.input_rate!r}"
                )


class MpcPhase(enum.IntEnum):
    """Launch phases with their own weights (one controller, time-varying weights)."""

    SLIP = 0
    LOCKUP = 1
    ENGAGED = 2


def default_weights(phase: MpcPhase) -> MpcWeights:
    """Starting weights per phase.

    SLIP: MATLAB defaults, track the engine- and wheel-speed references.
    LOCKUP: slip speed and its rate weighted heavily so both reach zero together (no lurch),
        clutch-torque moves damped.
    ENGAGED: small weights; the clutch is closed and the driveline is one inertia.
    """
    phase = MpcPhase(phase)
    if phase is MpcPhase.SLIP:
        return MpcWeights(output=(1.0, 1.0), input=(0.0, 0.0), input_rate=(0.1, 0.1))
    if phase is MpcPhase.LOCKUP:
        return MpcWeights(
            output=(0.2, 1.0),
            input=(0.0, 0.0),
            input_rate=(0.1, 0.2),
            slip_speed=3.0,
            slip_speed_rate=10.0,
        )
    return MpcWeights(output=(0.1, 0.1), input=(0.0, 0.0), input_rate=(0.1, 0.1))


class QpStatus(enum.IntEnum):
    """Outcome of one MPC step (integer codes for the TCU_Diag QpStatus signal)."""

    OPTIMAL = 0
    INACCURATE_FALLBACK = 1  # solved inaccurate, iteration or time limit, non-finite solution
    INFEASIBLE_FALLBACK = 2  # OSQP reported primal or dual infeasibility
    SOLVER_ERROR_FALLBACK = 3  # any other OSQP outcome

    @property
    def is_fallback(self) -> bool:
        return self is not QpStatus.OPTIMAL


@dataclass(frozen=True)
class MpcProblem:
    """The data of one MPC solve: weights, state, previous input, load, reference.

    What `LaunchMpc.solve` was given, kept for replays and benchmarks; starts_launch marks the
    first solve after a reset (a new launch).
    """

    weights: MpcWeights
    x0_rad_s: tuple[float, float]
    u_prev_nm: tuple[float, float]
    load_torque_nm: float
    reference_rad_s: np.ndarray | tuple[float, float]
    starts_launch: bool = False


@dataclass(frozen=True)
class MpcSolution:
    """One MPC step: the move to apply and how it was obtained.

    engine_torque_nm, clutch_torque_nm: the first move u(0), always within the hard bounds
        (10)-(11) and, whenever the bounds allow it, the rate limit (12).
    slack: eps in rad/s (soft-bound relaxation of the plan; for a fallback, the smallest eps
        that its held input would need).
    solve_time_us: OSQP vector update + solve, measured with time.perf_counter_ns.
    iterations: OSQP ADMM iterations.
    predicted_outputs: (P, 2) [w_e, w_w] in rad/s for the returned plan.
    planned_inputs: (M, 2) [T_e, T_fc] in Nm, the control-horizon moves.
    osqp_status: OSQP's status text; polished: OSQP's solution polishing succeeded.
    """

    engine_torque_nm: float
    clutch_torque_nm: float
    status: QpStatus
    slack: float
    solve_time_us: float
    iterations: int
    predicted_outputs: np.ndarray = field(repr=False)
    planned_inputs: np.ndarray = field(repr=False)
    osqp_status: str = ""
    polished: bool = False

    @property
    def fallback(self) -> bool:
        return self.status.is_fallback


@dataclass(frozen=True)
class DenseQp:
    """The MPC QP in dense form: minimise 0.5 z'Hz + f'z subject to lower <= A z <= upper.

    Rows of A, in order: n_simple_bounds identity rows (simple bounds on z), M engine-torque
    rate rows (T_e(i) - T_e(i-1), the first against u_prev through its bounds), then P rows
    each of w_e(j) + eps >= w_e_min, w_e(j) - eps <= w_e_max and w_c(j) + eps >= w_c_min
    (j = 1..P; in rad/s times soft_row_scale_s_rad, free response moved into the bounds).
    The first move in Nm is first_move_matrix @ z (no offset: z is scaled inputs); the plan is
    plan_matrix @ z reshaped to (M, 2); the slack in rad/s is slack_scale_rad_s * z[-1].
    Infinite bounds are +-inf.
    """

    hessian: np.ndarray
    gradient: np.ndarray
    constraint_matrix: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    n_simple_bounds: int
    first_move_matrix: np.ndarray
    plan_matrix: np.ndarray
    slack_scale_rad_s: float

    def first_move_nm(self, z: np.ndarray) -> np.ndarray:
        return self.first_move_matrix @ np.asarray(z, dtype=float)

    def plan_nm(self, z: np.ndarray) -> np.ndarray:
        return (self.plan_matrix @ np.asarray(z, dtype=float)).reshape(-1, N_INPUTS)


# --------------------------------------------------------------------------------------------
# Condensed QP construction
# --------------------------------------------------------------------------------------------


class _CostMaps:
    """What depends on the weights: the Hessian and the gradient f = f0 + K @ data."""

    def __init__(
        self, hessian: np.ndarray, gradient_map: np.ndarray, gradient0: np.ndarray
    ) -> None:
        self.hessian = hessian
        self.gradient_map = gradient_map
        self.gradient0 = gradient0


class _CondensedQp:
    """Prediction matrices and the constant constraint matrix of the condensed MPC QP.

    All QP data are affine in the step data vector d = [x0 (2), T_w (1), reference (2P),
    u_target (2P), u_prev (2)]: f = K d (K depends on the weights), lower = l0 + L d,
    upper = u0 + U d (constant maps). The maps are built once (K once per weight set), so a
    step costs a few matrix-vector products.
    """

    def __init__(self, driveline: DrivelineParams, params: MpcParams) -> None:
        self.driveline = driveline
        self.params = params
        p_h, m_h = params.prediction_horizon, params.control_horizon
        self.p, self.m = p_h, m_h
        self.n_u = N_INPUTS * m_h
        self.n = self.n_u + 1
        a_d, b_full = discretize(driveline, params.dt_s)
        b_u, b_w = b_full[:, :2], b_full[:, 2]
        self.a_d, self.b_u, self.b_w = a_d, b_u, b_w
        ratio = driveline.total_ratio
        self.ratio = ratio

        # Stacked outputs Y = [w_e1, w_w1, ..., w_eP, w_wP] = Phi x0 + Gw T_w + Gu U, with
        # U = [u_0, u_1, u_2] (Nm) and the last move held to the end of the horizon.
        phi = np.zeros((p_h, 2, 2))
        g_w = np.zeros((p_h, 2))
        g_u = np.zeros((p_h, 2, self.n_u))
        a_pow = [np.linalg.matrix_power(a_d, k) for k in range(p_h + 1)]
        for j in range(1, p_h + 1):
            phi[j - 1] = a_pow[j]
            for i in range(j):  # the input applied at step i acts through A^(j-1-i)
                blk = a_pow[j - 1 - i]
                g_w[j - 1] += blk @ b_w
                mi = min(i, m_h - 1)
                g_u[j - 1][:, 2 * mi : 2 * mi + 2] += blk @ b_u
        self.phi = phi.reshape(2 * p_h, 2)
        self.g_w = g_w.reshape(2 * p_h)
        self.g_u = g_u.reshape(2 * p_h, self.n_u)
        self.sel_we = np.arange(0, 2 * p_h, 2)
        self.sel_ww = np.arange(1, 2 * p_h, 2)

        # Step data vector layout.
        n_d = 2 + 1 + 2 * p_h + 2 * p_h + 2
        self.n_data = n_d
        i_x, i_w = slice(0, 2), 2
        i_r = slice(3, 3 + 2 * p_h)
        i_t = slice(3 + 2 * p_h, 3 + 4 * p_h)
        i_up = slice(3 + 4 * p_h, n_d)
        self._i_x, self._i_w, self._i_r, self._i_t, self._i_up = i_x, i_w, i_r, i_t, i_up
        free = np.zeros((2 * p_h, n_d))  # free response Phi x0 + Gw T_w as a map of d
        free[:, i_x] = self.phi
        free[:, i_w] = self.g_w
        self.free_map = free

        # Cost terms sum_k |W_k (M_k U + C_k d)|^2 of (15) and the slip-speed terms.
        slip = np.zeros((p_h, 2 * p_h))  # s_j = w_e,j - r1 rd w_w,j
        slip[np.arange(p_h), self.sel_we] = 1.0
        slip[np.arange(p_h), self.sel_ww] = -ratio
        slip_diff = (np.eye(p_h) - np.eye(p_h, k=-1)) @ slip  # s_j - s_{j-1} (j >= 2)
        c_y = free.copy()
        c_y[:, i_r] -= np.eye(2 * p_h)  # Y - R
        c_slip_rate = slip_diff @ free
        c_slip_rate[0, i_x] -= np.array([1.0, -ratio])  # s_1 - s_0, s_0 from x0
        hold = np.zeros((N_INPUTS * p_h, self.n_u))
        for i in range(p_h):
            mi = min(i, m_h - 1)
            hold[2 * i : 2 * i + 2, 2 * mi : 2 * mi + 2] = np.eye(2)
        c_u = np.zeros((N_INPUTS * p_h, n_d))
        c_u[:, i_t] = -np.eye(2 * p_h)  # u_i - u_target_i
        delta = np.eye(self.n_u) - np.eye(self.n_u, k=-2)  # du_i = u_i - u_{i-1}
        c_du = np.zeros((self.n_u, n_d))
        c_du[:2, i_up] = -np.eye(2)
        self._terms = (
            ("output", self.g_u, c_y),
            ("slip_speed", slip @ self.g_u, slip @ c_y),
            ("slip_speed_rate", slip_diff @ self.g_u, c_slip_rate),
            ("input", hold, c_u),
            ("input_rate", delta, c_du),
        )

        s_u = params.input_scale_nm
        s_e = params.slack_scale_rad_s
        self.s_u, self.s_e = s_u, s_e

        # Constraint rows: simple bounds on z (n), engine-torque rate (M), soft w_e >= min (P),
        # soft w_e <= max (P), soft w_c >= min (P). Soft rows are in rad/s times
        # soft_row_scale_s_rad (row scaling changes OSQP's convergence, not the solution).
        rate = np.zeros((m_h, self.n))
        for i in range(m_h):
            rate[i, 2 * i] = 1.0
            if i > 0:
                rate[i, 2 * (i - 1)] = -1.0
        rs = params.soft_row_scale_s_rad
        g_we = self.g_u[self.sel_we] * s_u
        g_wc = ratio * self.g_u[self.sel_ww] * s_u
        col_eps = np.full((p_h, 1), s_e)
        self.a_mat = np.vstack(
            [
                np.eye(self.n),
                rate,
                np.hstack([g_we, col_eps]) * rs,
                np.hstack([g_we, -col_eps]) * rs,
                np.hstack([g_wc, col_eps]) * rs,
            ]
        )
        self.n_rows = self.a_mat.shape[0]

        inf = np.inf
        prm = params
        lo_b = np.empty(self.n)
        hi_b = np.empty(self.n)
        lo_b[0 : self.n_u : 2] = prm.engine_torque_min_nm / s_u
        hi_b[0 : self.n_u : 2] = prm.engine_torque_max_nm / s_u
        lo_b[1 : self.n_u : 2] = prm.clutch_torque_min_nm / s_u
        hi_b[1 : self.n_u : 2] = prm.clutch_torque_max_nm / s_u
        lo_b[-1], hi_b[-1] = 0.0, inf
        d_max = prm.engine_torque_rate_max_nm_per_step / s_u
        full = np.full(p_h, inf)
        self.lower0 = np.concatenate(
            [
                lo_b,
                np.full(m_h, -d_max),
                np.full(p_h, prm.engine_speed_min_rad_s * rs),
                -full,
                np.full(p_h, prm.clutch_speed_min_rad_s * rs),
            ]
        )
        self.upper0 = np.concatenate(
            [hi_b, np.full(m_h, d_max), full, np.full(p_h, prm.engine_speed_max_rad_s * rs), full]
        )
        # Data-dependent parts: the free response moves the soft rows, u_prev the first rate row.
        bound_map = np.zeros((self.n_rows, n_d))
        r0 = self.n + m_h
        bound_map[self.n, i_up.start] = 1.0 / s_u
        bound_map[r0 : r0 + p_h] = -free[self.sel_we] * rs
        bound_map[r0 + p_h : r0 + 2 * p_h] = -free[self.sel_we] * rs
        bound_map[r0 + 2 * p_h :] = -ratio * free[self.sel_ww] * rs
        self.lower_map = bound_map.copy()
        self.upper_map = bound_map.copy()
        self.lower_map[r0 + p_h : r0 + 2 * p_h] = 0.0  # w_e <= max row: no lower bound
        self.upper_map[r0 : r0 + p_h] = 0.0  # w_e >= min row: no upper bound
        self.upper_map[r0 + 2 * p_h :] = 0.0  # w_c >= min row: no upper bound

        self.first_move_matrix = np.zeros((N_INPUTS, self.n))
        self.first_move_matrix[:, :2] = np.eye(2) * s_u
        self.plan_matrix = np.zeros((self.n_u, self.n))
        self.plan_matrix[:, : self.n_u] = np.eye(self.n_u) * s_u

    def cost_maps(self, weights: MpcWeights) -> _CostMaps:
        """Hessian H (of 0.5 z'Hz) and gradient map K (f = K d) for the given weights."""
        p_h, m_h = self.p, self.m
        w2 = {
            "output": np.tile(np.asarray(weights.output) ** 2, p_h),
            "slip_speed": np.full(p_h, weights.slip_speed**2),
            "slip_speed_rate": np.full(p_h, weights.slip_speed_rate**2),
            "input": np.tile(np.asarray(weights.input) ** 2, p_h),
            "input_rate": np.tile(np.asarray(weights.input_rate) ** 2, m_h),
        }
        h_uu = np.zeros((self.n_u, self.n_u))
        k_u = np.zeros((self.n_u, self.n_data))
        for name, m_k, c_k in self._terms:
            wm = w2[name][:, None] * m_k
            h_uu += m_k.T @ wm
            k_u += wm.T @ c_k
        h = np.zeros((self.n, self.n))
        h[: self.n_u, : self.n_u] = 2.0 * self.s_u**2 * h_uu
        h[-1, -1] = 2.0 * self.params.slack_weight * self.s_e**2
        k = np.zeros((self.n, self.n_data))
        k[: self.n_u] = 2.0 * self.s_u * k_u
        f0 = np.zeros(self.n)
        f0[-1] = self.params.slack_linear_weight * self.s_e
        return _CostMaps(0.5 * (h + h.T), k, f0)

    def data_vector(
        self,
        x0: np.ndarray,
        u_prev: np.ndarray,
        load_nm: float,
        reference: np.ndarray,
        u_target: np.ndarray,
    ) -> np.ndarray:
        d = np.empty(self.n_data)
        d[self._i_x] = x0
        d[self._i_w] = load_nm
        d[self._i_r] = reference.reshape(-1)
        d[self._i_t] = u_target.reshape(-1)
        d[self._i_up] = u_prev
        return d

    def vectors(
        self, maps: _CostMaps, data: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f, lower, upper) of the QP for one step's data vector."""
        return (
            maps.gradient0 + maps.gradient_map @ data,
            self.lower0 + self.lower_map @ data,
            self.upper0 + self.upper_map @ data,
        )

    def predict(self, x0: np.ndarray, load_nm: float, plan_nm: np.ndarray) -> np.ndarray:
        """(P, 2) predicted outputs [w_e, w_w] for a (M, 2) plan (last move held)."""
        y = self.phi @ x0 + self.g_w * load_nm + self.g_u @ plan_nm.reshape(self.n_u)
        return y.reshape(self.p, 2)

    def min_slack(self, predicted: np.ndarray) -> float:
        """Smallest eps with which a predicted output trajectory meets the soft bounds."""
        prm = self.params
        w_e, w_c = predicted[:, 0], self.ratio * predicted[:, 1]
        return max(
            0.0,
            float(np.max(prm.engine_speed_min_rad_s - w_e)),
            float(np.max(w_e - prm.engine_speed_max_rad_s)),
            float(np.max(prm.clutch_speed_min_rad_s - w_c)),
        )


def _as_state(x0_rad_s: Sequence[float]) -> np.ndarray:
    x0 = np.asarray(x0_rad_s, dtype=float)
    if x0.shape != (2,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0_rad_s must be two finite speeds (w_e, w_w), got {x0_rad_s!r}")
    return x0


def _as_input(u_prev_nm: Sequence[float]) -> np.ndarray:
    u = np.asarray(u_prev_nm, dtype=float)
    if u.shape != (2,) or not np.all(np.isfinite(u)):
        raise ValueError(f"u_prev_nm must be two finite torques (T_e, T_fc), got {u_prev_nm!r}")
    return u


def _as_trajectory(name: str, value: object, horizon: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape == (2,):
        arr = np.tile(arr, (horizon, 1))
    if arr.shape != (horizon, 2) or not np.all(np.isfinite(arr)):
        raise ValueError(
            f"{name} must be finite with shape (2,) (held) or ({horizon}, 2), "
            f"got shape {np.shape(value)}"
        )
    return arr


def _step_data(
    qp: _CondensedQp,
    x0_rad_s: Sequence[float],
    u_prev_nm: Sequence[float],
    load_torque_nm: float,
    reference: object,
    u_target: object | None,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    x0 = _as_state(x0_rad_s)
    u_prev = _as_input(u_prev_nm)
    load = _finite("load_torque_nm", load_torque_nm)
    ref = _as_trajectory("reference", reference, qp.p)
    target = np.zeros((qp.p, 2)) if u_target is None else _as_trajectory("u_target", u_target, qp.p)
    return x0, u_prev, load, ref, target


def _data_vector(qp: _CondensedQp, *args: object) -> np.ndarray:
    return qp.data_vector(*_step_data(qp, *args))


def _dense_qp(qp: _CondensedQp, h: np.ndarray, f, lower, upper) -> DenseQp:
    return DenseQp(
        hessian=h.copy(),
        gradient=f,
        constraint_matrix=qp.a_mat.copy(),
        lower=lower,
        upper=upper,
        n_simple_bounds=qp.n,
        first_move_matrix=qp.first_move_matrix.copy(),
        plan_matrix=qp.plan_matrix.copy(),
        slack_scale_rad_s=qp.s_e,
    )


def build_qp(
    driveline: DrivelineParams,
    params: MpcParams,
    weights: MpcWeights,
    x0_rad_s: Sequence[float],
    u_prev_nm: Sequence[float],
    load_torque_nm: float,
    reference: object,
    u_target: object | None = None,
) -> DenseQp:
    """The dense QP that `LaunchMpc.solve` hands to OSQP for the same data (see the module doc).

    For repeated use prefer `LaunchMpc.build_qp`, which reuses the prediction matrices.
    """
    qp = _CondensedQp(driveline, params)
    maps = qp.cost_maps(weights)
    data = _data_vector(qp, x0_rad_s, u_prev_nm, load_torque_nm, reference, u_target)
    f, lower, upper = qp.vectors(maps, data)
    return _dense_qp(qp, maps.hessian, f, lower, upper)


# --------------------------------------------------------------------------------------------
# The controller
# --------------------------------------------------------------------------------------------


def _triu_pattern(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full upper-triangular CSC pattern (rows, cols, indptr), column-major."""
    rows, cols = [], []
    for j in range(n):
        for i in range(j + 1):
            rows.append(i)
            cols.append(j)
    indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
    return np.asarray(rows), np.asarray(cols), indptr


class LaunchMpc:
    """One constrained MPC for the whole launch, built once on OSQP (see the module doc).

    `set_weights` switches the phase weights (rewrites OSQP's P values, same sparsity);
    `solve` updates q, l, u only and warm-starts from the previous solution. A failed or
    inaccurate solve returns a safe bounded fallback (the previous plan shifted, or else the
    previous input, projected onto the hard bounds and the rate limit) flagged in `status`.
    """

    def __init__(
        self,
        driveline: DrivelineParams | None = None,
        params: MpcParams | None = None,
        weights: MpcWeights | None = None,
    ) -> None:
        self.driveline = driveline if driveline is not None else DrivelineParams()
        self.params = params if params is not None else MpcParams()
        self._qp = _CondensedQp(self.driveline, self.params)
        self._weights = weights if weights is not None else default_weights(MpcPhase.SLIP)
        self._maps = self._qp.cost_maps(self._weights)
        self._hessian = self._maps.hessian
        n = self._qp.n
        self._p_rows, self._p_cols, p_indptr = _triu_pattern(n)
        p_mat = sp.csc_matrix(
            (self._hessian[self._p_rows, self._p_cols], self._p_rows, p_indptr), shape=(n, n)
        )
        a_mat = sp.csc_matrix(self._qp.a_mat)
        # Vectors for a neutral start (idle, no torque); replaced at the first solve.
        f, lower, upper = self._qp.vectors(self._maps, np.zeros(self._qp.n_data))
        prm = self.params
        self._solver = osqp.OSQP()
        self._solver.setup(
            p_mat,
            f,
            a_mat,
            lower,
            upper,
            verbose=False,
            eps_abs=prm.osqp_eps_abs,
            eps_rel=prm.osqp_eps_rel,
            max_iter=prm.osqp_max_iter,
            polishing=prm.osqp_polish,
            polish_refine_iter=prm.osqp_polish_refine_iter,
            warm_starting=True,
            check_termination=prm.osqp_check_termination,
            # A fixed interval (not OSQP's timing-based automatic one) keeps runs reproducible.
            adaptive_rho_interval=prm.osqp_adaptive_rho_interval,
            scaling=prm.osqp_scaling,
            rho=prm.osqp_rho,
            time_limit=prm.osqp_time_limit_s if prm.osqp_time_limit_s > 0 else 1e10,
        )
        self._last_plan: np.ndarray | None = None  # (M, 2) Nm of the last optimal solve
        self._steps_since_plan = 0
        self._reset_warm_start = False

    @property
    def weights(self) -> MpcWeights:
        return self._weights

    @property
    def discrete_model(self) -> tuple[np.ndarray, np.ndarray]:
        """(A_d, B_d) of (9), B_d columns [T_e, T_fc, T_w]."""
        return self._qp.a_d.copy(), np.column_stack([self._qp.b_u, self._qp.b_w])

    def set_weights(self, weights: MpcWeights) -> None:
        """Switch the cost weights (e.g. on a phase change): updates OSQP's P values only."""
        if not isinstance(weights, MpcWeights):
            raise ValueError(f"weights must be an MpcWeights, got {weights!r}")
        if weights == self._weights:
            return
        self._weights = weights
        self._maps = self._qp.cost_maps(weights)
        self._hessian = self._maps.hessian
        self._solver.update(Px=self._hessian[self._p_rows, self._p_cols])

    def reset(self) -> None:
        """Forget the stored plan and the warm start (e.g. at the start of a new launch)."""
        self._last_plan = None
        self._steps_since_plan = 0
        self._reset_warm_start = True

    def build_qp(
        self,
        x0_rad_s: Sequence[float],
        u_prev_nm: Sequence[float],
        load_torque_nm: float,
        reference: object,
        u_target: object | None = None,
    ) -> DenseQp:
        """The dense QP that `solve` would hand to OSQP for this data and the current weights."""
        data = _data_vector(self._qp, x0_rad_s, u_prev_nm, load_torque_nm, reference, u_target)
        f, lower, upper = self._qp.vectors(self._maps, data)
        return _dense_qp(self._qp, self._hessian, f, lower, upper)

    def solve(
        self,
        x0_rad_s: Sequence[float],
        u_prev_nm: Sequence[float],
        load_torque_nm: float,
        reference: object,
        u_target: object | None = None,
    ) -> MpcSolution:
        """One MPC step (9)-(15).

        x0_rad_s: measured (w_e, w_w). u_prev_nm: the input applied in the last step (T_e, T_fc),
        the origin of the rate limit (12) and of du_0. load_torque_nm: T_w, held over the
        horizon. reference: (w_e, w_w) held, or (P, 2) for y(1..P). u_target: (T_e, T_fc) held,
        or (P, 2) for u(0..P-1); None means zero (used only with a positive input weight).
        """
        qp = self._qp
        x0, u_prev, load, ref, target = _step_data(
            qp, x0_rad_s, u_prev_nm, load_torque_nm, reference, u_target
        )
        f, lower, upper = qp.vectors(self._maps, qp.data_vector(x0, u_prev, load, ref, target))
        if self._reset_warm_start:
            self._solver.warm_start(x=np.zeros(qp.n), y=np.zeros(qp.n_rows))
            self._reset_warm_start = False
        t0 = time.perf_counter_ns()
        self._solver.update(q=f, l=lower, u=upper)
        result = self._solver.solve(raise_error=False)
        iterations = int(result.info.iter)
        solve_time_us = (time.perf_counter_ns() - t0) / 1000.0
        info = result.info
        status_val = int(info.status_val)

        z = None if result.x is None else np.asarray(result.x, dtype=float)
        status = QpStatus.OPTIMAL
        polished = int(info.status_polish) == _OSQP_POLISH_SUCCESS
        if status_val == _OSQP_SOLVED:
            # Accuracy comes from the tight ADMM tolerances; a successful polish makes the
            # solution exact on its active set. A failed polish (typically a soft bound active
            # with a near-zero slack) leaves the ADMM solution, which is still within
            # tolerance, so it is accepted and reported as not polished.
            if z is None or z.shape != (qp.n,) or not np.all(np.isfinite(z)):
                status = QpStatus.INACCURATE_FALLBACK
        elif status_val in _OSQP_INACCURATE:
            status = QpStatus.INACCURATE_FALLBACK
        elif status_val in _OSQP_INFEASIBLE:
            status = QpStatus.INFEASIBLE_FALLBACK
        else:
            status = QpStatus.SOLVER_ERROR_FALLBACK

        if status is QpStatus.OPTIMAL:
            assert z is not None
            plan = self._project_plan(qp.plan_matrix @ z, u_prev)
            slack = max(0.0, float(z[-1]) * qp.s_e)
            self._last_plan = plan
            self._steps_since_plan = 0
        else:
            plan = self._fallback_plan(u_prev)
            slack = float("nan")
            self._reset_warm_start = True
        predicted = qp.predict(x0, load, plan)
        if status is not QpStatus.OPTIMAL:
            slack = qp.min_slack(predicted)
        return MpcSolution(
            engine_torque_nm=float(plan[0, 0]),
            clutch_torque_nm=float(plan[0, 1]),
            status=status,
            slack=slack,
            solve_time_us=solve_time_us,
            iterations=iterations,
            predicted_outputs=predicted,
            planned_inputs=plan,
            osqp_status=str(info.status),
            polished=polished,
        )

    # -- safety ---------------------------------------------------------------------------

    def _project_plan(self, plan_flat: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """Clip a plan onto the hard bounds and the rate limit along the horizon.

        For an optimal OSQP solution this only removes round-off (<= the solver tolerance);
        for a fallback it is what makes the input safe. If the previous engine torque lies
        farther outside the bounds than one rate step, the bounds win over the rate limit (the
        move goes to the nearest bound).
        """
        prm = self.params
        plan = np.asarray(plan_flat, dtype=float).reshape(-1, 2).copy()
        prev_te = float(u_prev[0])
        d = prm.engine_torque_rate_max_nm_per_step
        for i in range(plan.shape[0]):
            lo = max(prm.engine_torque_min_nm, prev_te - d)
            hi = min(prm.engine_torque_max_nm, prev_te + d)
            if lo > hi:  # rate window outside the bounds: the bound nearest to prev_te
                lo = hi = min(max(prev_te, prm.engine_torque_min_nm), prm.engine_torque_max_nm)
            plan[i, 0] = min(max(plan[i, 0], lo), hi)
            plan[i, 1] = min(max(plan[i, 1], prm.clutch_torque_min_nm), prm.clutch_torque_max_nm)
            prev_te = plan[i, 0]
        return plan

    def _fallback_plan(self, u_prev: np.ndarray) -> np.ndarray:
        """Previous optimal plan shifted by the steps since it was computed (last move held),
        or the previous input held; projected onto the hard constraints."""
        m_h = self._qp.m
        if self._last_plan is not None:
            self._steps_since_plan += 1
            k = self._steps_since_plan
            idx = np.minimum(np.arange(k, k + m_h), m_h - 1)
            candidate = self._last_plan[idx]
        else:
            candidate = np.tile(u_prev, (m_h, 1))
        return self._project_plan(candidate.reshape(-1), u_prev)
