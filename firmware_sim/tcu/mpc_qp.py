"""The condensed QP of the launch MPC, equations (9)-(15): prediction, cost and constraint rows.

Model: the ZOH discretisation (9) of the slip-phase driveline (4)-(5) at dt, states and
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
  + sum_j w_slip^2 (s_j - s_ref_j)^2
  + sum_j w_slip_rate^2 (s_j - s_{j-1} - (s_ref_j - s_ref_{j-1}))^2
with the slip speed s = w_e - r1 rd w_w (s_ref from the reference; s_ref_0, which the data do
not hold, taken as s_ref_1 - (s_ref_2 - s_ref_1)), so the lock-up can ask for the slip speed and
its rate to follow the plan's landing onto zero together (no lurch).

Decision vector (also what `build_qp` returns, so an exact dense solver can solve the very same
QP): z = [T_e(0), T_fc(0), T_e(1), T_fc(1), T_e(2), T_fc(2)] / input_scale_nm, eps / slack_scale.

Every QP datum is affine in the step data vector d = [x0 (2), T_w (1), reference (2P),
u_target (2P), u_prev (2)]: f = K d (K depends on the weights), lower = l0 + L d,
upper = u0 + U d (constant maps). `CondensedQp` builds the maps once (K once per weight set),
so a step costs a few matrix-vector products. The controller (`firmware_sim.tcu.mpc`) hands
these vectors to OSQP.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from firmware_sim._frozen import quick_init
from firmware_sim.tcu.driveline_model import DrivelineParams, discretize
from firmware_sim.tcu.mpc_params import MpcParams, MpcWeights

__all__ = [
    "N_INPUTS",
    "CondensedQp",
    "CostMaps",
    "DenseQp",
    "StepData",
    "build_qp",
    "step_data",
    "step_vector",
]

N_INPUTS = 2  # manipulated: T_e, T_fc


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


@dataclass(frozen=True)
class CostMaps:
    """What depends on the weights: the Hessian and the gradient f = gradient0 + K @ data."""

    hessian: np.ndarray
    gradient_map: np.ndarray
    gradient0: np.ndarray


@dataclass(frozen=True)
class _Layout:
    """Where each part of the step data vector d lies."""

    n: int
    x: slice
    w: int
    r: slice
    t: slice
    up: slice

    @classmethod
    def for_horizon(cls, p_h: int) -> _Layout:
        n_d = 2 + 1 + 2 * p_h + 2 * p_h + 2
        return cls(
            n=n_d,
            x=slice(0, 2),
            w=2,
            r=slice(3, 3 + 2 * p_h),
            t=slice(3 + 2 * p_h, 3 + 4 * p_h),
            up=slice(3 + 4 * p_h, n_d),
        )


def _prediction_matrices(
    a_d: np.ndarray, b_u: np.ndarray, b_w: np.ndarray, p_h: int, m_h: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phi, Gw, Gu of the stacked outputs Y = [w_e1, w_w1, ..., w_eP, w_wP] = Phi x0 + Gw T_w
    + Gu U of (9), with U = [u_0, ..., u_{M-1}] (Nm) and the last move held to the end."""
    n_u = N_INPUTS * m_h
    phi = np.zeros((p_h, 2, 2))
    g_w = np.zeros((p_h, 2))
    g_u = np.zeros((p_h, 2, n_u))
    a_pow = [np.linalg.matrix_power(a_d, k) for k in range(p_h + 1)]
    for j in range(1, p_h + 1):
        phi[j - 1] = a_pow[j]
        for i in range(j):  # the input applied at step i acts through A^(j-1-i)
            blk = a_pow[j - 1 - i]
            g_w[j - 1] += blk @ b_w
            mi = min(i, m_h - 1)
            g_u[j - 1][:, 2 * mi : 2 * mi + 2] += blk @ b_u
    return phi.reshape(2 * p_h, 2), g_w.reshape(2 * p_h), g_u.reshape(2 * p_h, n_u)


class CondensedQp:
    """Prediction matrices, cost maps and the constant constraint matrix of the MPC QP.

    See the module doc: every QP datum is affine in the step data vector, and the maps are
    built here once.
    """

    def __init__(self, driveline: DrivelineParams, params: MpcParams) -> None:
        self.driveline = driveline
        self.params = params
        p_h, m_h = params.prediction_horizon, params.control_horizon
        self.p, self.m = p_h, m_h
        self.n_u = N_INPUTS * m_h
        self.n = self.n_u + 1
        a_d, b_full = discretize(driveline, params.dt_s)
        self.a_d, self.b_u, self.b_w = a_d, b_full[:, :2], b_full[:, 2]
        self.ratio = driveline.total_ratio
        self.phi, self.g_w, self.g_u = _prediction_matrices(a_d, self.b_u, self.b_w, p_h, m_h)
        self.sel_we = np.arange(0, 2 * p_h, 2)
        self.sel_ww = np.arange(1, 2 * p_h, 2)
        self._layout = lay = _Layout.for_horizon(p_h)
        self.n_data = lay.n
        free = np.zeros((2 * p_h, lay.n))  # free response Phi x0 + Gw T_w as a map of d
        free[:, lay.x] = self.phi
        free[:, lay.w] = self.g_w
        self.free_map = free
        self._terms = self._cost_terms()
        self.s_u, self.s_e = params.input_scale_nm, params.slack_scale_rad_s
        self.a_mat = self._constraint_matrix()
        self.n_rows = self.a_mat.shape[0]
        self.lower0, self.upper0 = self._constant_bounds()
        self.lower_map, self.upper_map = self._bound_maps()
        self.first_move_matrix = np.zeros((N_INPUTS, self.n))
        self.first_move_matrix[:, :2] = np.eye(2) * self.s_u
        self.plan_matrix = np.zeros((self.n_u, self.n))
        self.plan_matrix[:, : self.n_u] = np.eye(self.n_u) * self.s_u

    @property
    def layout(self) -> _Layout:
        """Where each part of the step data vector lies (slices x, r, t, up; index w)."""
        return self._layout

    # -- construction ---------------------------------------------------------------------------
    def _cost_terms(self) -> tuple[tuple[str, np.ndarray, np.ndarray], ...]:
        """The terms sum_k |W_k (M_k U + C_k d)|^2 of (15) and the slip-speed terms."""
        p_h, m_h, lay, ratio, free = self.p, self.m, self._layout, self.ratio, self.free_map
        slip = np.zeros((p_h, 2 * p_h))  # s_j = w_e,j - r1 rd w_w,j
        slip[np.arange(p_h), self.sel_we] = 1.0
        slip[np.arange(p_h), self.sel_ww] = -ratio
        slip_diff = (np.eye(p_h) - np.eye(p_h, k=-1)) @ slip  # s_j - s_{j-1} (j >= 2)
        c_y = free.copy()
        c_y[:, lay.r] -= np.eye(2 * p_h)  # Y - R
        c_slip_rate = slip_diff @ free
        c_slip_rate[0, lay.x] -= np.array([1.0, -ratio])  # s_1 - s_0, s_0 from x0
        # less the reference's slip change (s_ref_1 - s_ref_0 taken as s_ref_2 - s_ref_1)
        ref_diff = slip_diff.copy()
        ref_diff[0] = slip_diff[1] if p_h > 1 else 0.0
        c_slip_rate[:, lay.r] -= ref_diff
        hold = np.zeros((N_INPUTS * p_h, self.n_u))
        for i in range(p_h):
            mi = min(i, m_h - 1)
            hold[2 * i : 2 * i + 2, 2 * mi : 2 * mi + 2] = np.eye(2)
        c_u = np.zeros((N_INPUTS * p_h, lay.n))
        c_u[:, lay.t] = -np.eye(2 * p_h)  # u_i - u_target_i
        delta = np.eye(self.n_u) - np.eye(self.n_u, k=-2)  # du_i = u_i - u_{i-1}
        c_du = np.zeros((self.n_u, lay.n))
        c_du[:2, lay.up] = -np.eye(2)
        return (
            ("output", self.g_u, c_y),
            ("slip_speed", slip @ self.g_u, slip @ c_y),
            ("slip_speed_rate", slip_diff @ self.g_u, c_slip_rate),
            ("input", hold, c_u),
            ("input_rate", delta, c_du),
        )

    def _constraint_matrix(self) -> np.ndarray:
        """Rows: simple bounds on z (n), engine-torque rate (M), soft w_e >= min (P), soft
        w_e <= max (P), soft w_c >= min (P). Soft rows are in rad/s times soft_row_scale_s_rad
        (row scaling changes OSQP's convergence, not the solution)."""
        p_h, m_h, s_u = self.p, self.m, self.s_u
        rate = np.zeros((m_h, self.n))
        for i in range(m_h):
            rate[i, 2 * i] = 1.0
            if i > 0:
                rate[i, 2 * (i - 1)] = -1.0
        rs = self.params.soft_row_scale_s_rad
        g_we = self.g_u[self.sel_we] * s_u
        g_wc = self.ratio * self.g_u[self.sel_ww] * s_u
        col_eps = np.full((p_h, 1), self.s_e)
        return np.vstack(
            [
                np.eye(self.n),
                rate,
                np.hstack([g_we, col_eps]) * rs,
                np.hstack([g_we, -col_eps]) * rs,
                np.hstack([g_wc, col_eps]) * rs,
            ]
        )

    def _constant_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(l0, u0): the bounds (10)-(14) without the data-dependent parts."""
        prm, p_h, m_h, s_u = self.params, self.p, self.m, self.s_u
        rs = prm.soft_row_scale_s_rad
        inf = np.inf
        lo_b = np.empty(self.n)
        hi_b = np.empty(self.n)
        lo_b[0 : self.n_u : 2] = prm.engine_torque_min_nm / s_u
        hi_b[0 : self.n_u : 2] = prm.engine_torque_max_nm / s_u
        lo_b[1 : self.n_u : 2] = prm.clutch_torque_min_nm / s_u
        hi_b[1 : self.n_u : 2] = prm.clutch_torque_max_nm / s_u
        lo_b[-1], hi_b[-1] = 0.0, inf
        d_max = prm.engine_torque_rate_max_nm_per_step / s_u
        full = np.full(p_h, inf)
        lower0 = np.concatenate(
            [
                lo_b,
                np.full(m_h, -d_max),
                np.full(p_h, prm.engine_speed_min_rad_s * rs),
                -full,
                np.full(p_h, prm.clutch_speed_min_rad_s * rs),
            ]
        )
        upper0 = np.concatenate(
            [hi_b, np.full(m_h, d_max), full, np.full(p_h, prm.engine_speed_max_rad_s * rs), full]
        )
        return lower0, upper0

    def _bound_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(L, U): the free response moves the soft rows, u_prev the first rate row."""
        p_h, m_h, free, rs = self.p, self.m, self.free_map, self.params.soft_row_scale_s_rad
        bound_map = np.zeros((self.n_rows, self.n_data))
        r0 = self.n + m_h
        bound_map[self.n, self._layout.up.start] = 1.0 / self.s_u
        bound_map[r0 : r0 + p_h] = -free[self.sel_we] * rs
        bound_map[r0 + p_h : r0 + 2 * p_h] = -free[self.sel_we] * rs
        bound_map[r0 + 2 * p_h :] = -self.ratio * free[self.sel_ww] * rs
        lower_map = bound_map.copy()
        upper_map = bound_map.copy()
        lower_map[r0 + p_h : r0 + 2 * p_h] = 0.0  # w_e <= max row: no lower bound
        upper_map[r0 : r0 + p_h] = 0.0  # w_e >= min row: no upper bound
        upper_map[r0 + 2 * p_h :] = 0.0  # w_c >= min row: no upper bound
        return lower_map, upper_map

    # -- per weight set and per step ----------------------------------------------------------
    def cost_maps(self, weights: MpcWeights) -> CostMaps:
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
        return CostMaps(0.5 * (h + h.T), k, f0)

    def data_vector(self, step: StepData) -> np.ndarray:
        """The data vector d of one step (the layout of the module doc: x0, T_w, reference,
        u_target, u_prev)."""
        return _data_vector(step.x0, step.load_nm, step.reference, step.u_target, step.u_prev)

    def vectors(
        self, maps: CostMaps, data: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f, lower, upper) of the QP for one step's data vector."""
        return (
            maps.gradient0 + maps.gradient_map @ data,
            self.lower0 + self.lower_map @ data,
            self.upper0 + self.upper_map @ data,
        )

    def step_vectors(
        self, maps: CostMaps, step: StepData
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f, lower, upper) for one step: `vectors` of its data vector, with the simple bounds
        of the first engine-torque move narrowed to step.first_engine_bounds (see StepData)."""
        lo, hi = step.first_engine_bounds.tolist()
        return self.data_vectors(maps, self.data_vector(step), lo, hi)

    def data_vectors(
        self, maps: CostMaps, data: np.ndarray, first_low_nm: float, first_high_nm: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`step_vectors` of a data vector (the layout of the module doc) and the bounds of the
        first engine-torque move [Nm]: three matrix-vector products and two scalar bounds."""
        f, lower, upper = self.vectors(maps, data)
        lo, hi = first_low_nm / self.s_u, first_high_nm / self.s_u
        lower[0] = max(lower[0], lo)
        upper[0] = min(upper[0], hi)
        return f, lower, upper

    def data_of(
        self,
        x0: Sequence[float],
        load_nm: float,
        reference_flat: Sequence[float],
        target_flat: Sequence[float],
        u_prev: Sequence[float],
    ) -> np.ndarray:
        """The data vector d from the step's values in its layout (the module doc): x0 (2),
        T_w, the reference [w_e1, w_w1, ..., w_eP, w_wP], the input target [T_e0, T_fc0, ...,
        T_e,P-1, T_fc,P-1], u_prev (2). Lengths are checked (a programming error raises)."""
        if not (
            len(x0) == len(u_prev) == 2 and len(reference_flat) == len(target_flat) == 2 * self.p
        ):
            raise ValueError(
                f"data_of: x0 and u_prev must have 2 values, reference_flat and target_flat "
                f"{2 * self.p}, got {len(x0)}, {len(u_prev)}, {len(reference_flat)}, "
                f"{len(target_flat)}"
            )
        return np.array([*x0, load_nm, *reference_flat, *target_flat, *u_prev], dtype=float)

    def step_of(self, data: np.ndarray, first_low_nm: float, first_high_nm: float) -> StepData:
        """The StepData of a data vector (views into it) and first-move bounds."""
        lay = self._layout
        return StepData(
            x0=data[lay.x],
            u_prev=data[lay.up],
            load_nm=float(data[lay.w]),
            reference=data[lay.r].reshape(self.p, 2),
            u_target=data[lay.t].reshape(self.p, 2),
            first_engine_bounds=np.array([first_low_nm, first_high_nm], dtype=float),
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

    def dense(self, maps: CostMaps, step: StepData) -> DenseQp:
        """The dense QP for one step's data (finite data only: raises naming the bad one)."""
        bad = step.non_finite()
        if bad is not None:
            raise ValueError(f"{bad} must be finite, got {getattr(step, _FIELD_OF[bad])!r}")
        f, lower, upper = self.step_vectors(maps, step)
        return DenseQp(
            hessian=maps.hessian.copy(),
            gradient=f,
            constraint_matrix=self.a_mat.copy(),
            lower=lower,
            upper=upper,
            n_simple_bounds=self.n,
            first_move_matrix=self.first_move_matrix.copy(),
            plan_matrix=self.plan_matrix.copy(),
            slack_scale_rad_s=self.s_e,
        )


# ----------------------------------------------------------------------------------------------
# Step data
# ----------------------------------------------------------------------------------------------


@quick_init
@dataclass(frozen=True)
class StepData:
    """One step's data, shapes checked; the values may be non-finite (`non_finite` says which).

    x0: (w_e, w_w) [rad/s]; u_prev: (T_e, T_fc) [Nm] applied in the last step; load_nm: T_w;
    reference: (P, 2) [w_e, w_w] for y(1..P); u_target: (P, 2) [T_e, T_fc] for u(0..P-1);
    first_engine_bounds: (low, high) [Nm], a narrower range for the first engine-torque move
    T_e(0) than (10) (the caller's own limits on what it sends, e.g. the TCU's torque request
    through the ECU's lag; +-inf: none). They narrow the simple bounds of T_e(0) only; the
    rate rows (12) stay, so a range disjoint from u_prev +- 20 Nm makes the QP infeasible.
    """

    x0: np.ndarray
    u_prev: np.ndarray
    load_nm: float
    reference: np.ndarray
    u_target: np.ndarray
    first_engine_bounds: np.ndarray = field(default_factory=lambda: np.array([-np.inf, np.inf]))

    def non_finite(self) -> str | None:
        """The argument name of the first non-finite datum, None if all are finite."""
        if not np.all(np.isfinite(self.x0)):
            return "x0_rad_s"
        if not np.all(np.isfinite(self.u_prev)):
            return "u_prev_nm"
        if not math.isfinite(self.load_nm):
            return "load_torque_nm"
        if not np.all(np.isfinite(self.reference)):
            return "reference"
        if not np.all(np.isfinite(self.u_target)):
            return "u_target"
        if np.any(np.isnan(self.first_engine_bounds)):
            return "first_engine_bounds_nm"
        return None


_FIELD_OF = {
    "x0_rad_s": "x0",
    "u_prev_nm": "u_prev",
    "load_torque_nm": "load_nm",
    "reference": "reference",
    "u_target": "u_target",
    "first_engine_bounds_nm": "first_engine_bounds",
}


def _pair(name: str, value: Sequence[float], what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,):
        raise ValueError(f"{name} must be two {what}, got {value!r}")
    return arr


def _trajectory(name: str, value: npt.ArrayLike, horizon: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape == (2,):
        arr = np.tile(arr, (horizon, 1))
    if arr.shape != (horizon, 2):
        raise ValueError(
            f"{name} must have shape (2,) (held) or ({horizon}, 2), got shape {np.shape(value)}"
        )
    return arr


def _checked(
    horizon: int,
    x0_rad_s: Sequence[float],
    u_prev_nm: Sequence[float],
    load_torque_nm: float,
    reference: npt.ArrayLike,
    u_target: npt.ArrayLike | None,
    first_engine_bounds_nm: Sequence[float] | None,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """(x0, u_prev, load, reference (P, 2), u_target (P, 2), first bounds): `step_data`'s."""
    try:
        load = float(load_torque_nm)
    except (TypeError, ValueError):
        raise ValueError(f"load_torque_nm must be a number, got {load_torque_nm!r}") from None
    return (
        _pair("x0_rad_s", x0_rad_s, "speeds (w_e, w_w)"),
        _pair("u_prev_nm", u_prev_nm, "torques (T_e, T_fc)"),
        load,
        _trajectory("reference", reference, horizon),
        np.zeros((horizon, 2)) if u_target is None else _trajectory("u_target", u_target, horizon),
        np.array([-np.inf, np.inf])
        if first_engine_bounds_nm is None
        else _pair("first_engine_bounds_nm", first_engine_bounds_nm, "torques (low, high)"),
    )


def step_data(
    horizon: int,
    x0_rad_s: Sequence[float],
    u_prev_nm: Sequence[float],
    load_torque_nm: float,
    reference: npt.ArrayLike,
    u_target: npt.ArrayLike | None = None,
    first_engine_bounds_nm: Sequence[float] | None = None,
) -> StepData:
    """The step data as arrays (see `LaunchMpc.solve` for the arguments).

    A wrong shape or a non-number is a programming error and raises ValueError naming the
    argument; non-finite values are data and pass (the controller reports them as a status);
    first_engine_bounds_nm may be infinite (no bound on that side), not NaN.
    """
    x0, u_prev, load, ref, target, bounds = _checked(
        horizon, x0_rad_s, u_prev_nm, load_torque_nm, reference, u_target, first_engine_bounds_nm
    )
    return StepData(x0, u_prev, load, ref, target, bounds)


def step_vector(
    horizon: int,
    x0_rad_s: Sequence[float],
    u_prev_nm: Sequence[float],
    load_torque_nm: float,
    reference: npt.ArrayLike,
    u_target: npt.ArrayLike | None = None,
    first_engine_bounds_nm: Sequence[float] | None = None,
) -> tuple[np.ndarray, float, float]:
    """`step_data`'s checks, its data vector (`CondensedQp.data_vector`) and first-move
    bounds (low, high) as floats, without the StepData in between."""
    x0, u_prev, load, ref, target, bounds = _checked(
        horizon, x0_rad_s, u_prev_nm, load_torque_nm, reference, u_target, first_engine_bounds_nm
    )
    low, high = bounds.tolist()
    return _data_vector(x0, load, ref, target, u_prev), low, high


def _data_vector(
    x0: np.ndarray, load: float, reference: np.ndarray, u_target: np.ndarray, u_prev: np.ndarray
) -> np.ndarray:
    """d in the layout of the module doc (`_Layout`): x0, T_w, reference, u_target, u_prev."""
    return np.concatenate((x0, (load,), reference.ravel(), u_target.ravel(), u_prev))


def build_qp(
    driveline: DrivelineParams,
    params: MpcParams,
    weights: MpcWeights,
    x0_rad_s: Sequence[float],
    u_prev_nm: Sequence[float],
    load_torque_nm: float,
    reference: npt.ArrayLike,
    u_target: npt.ArrayLike | None = None,
    first_engine_bounds_nm: Sequence[float] | None = None,
) -> DenseQp:
    """The dense QP that `LaunchMpc.solve` hands to OSQP for the same data (see the module doc).

    For repeated use prefer `LaunchMpc.build_qp`, which reuses the prediction matrices.
    """
    qp = CondensedQp(driveline, params)
    step = step_data(
        qp.p, x0_rad_s, u_prev_nm, load_torque_nm, reference, u_target, first_engine_bounds_nm
    )
    return qp.dense(qp.cost_maps(weights), step)
