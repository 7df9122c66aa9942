"""The launch MPC controller of the paper, equations (9)-(15), solved with OSQP.

The QP is `firmware_sim.tcu.mpc_qp` (condensed, built once); its parameters and weights are
`firmware_sim.tcu.mpc_params`. Weights change with the phase but the controller is one QP, built
once: changing weights only rewrites OSQP's P values (fixed sparsity), each step updates only the
vectors q, l, u, and OSQP is warm-started.

Accuracy. With rho_eps = 1e5 the QP is stiff: when a soft bound is active its multiplier is
~1e6 times the tracking gradients, and OSQP at its default eps of 1e-3 misses the exact first
move by tens of Nm. Here: torques in units of 100 Nm, soft-bound rows in units of 10 rad/s, a
single Ruiz scaling pass, and two stages (settings chosen by measurement, docs/qp-solver.md):

1. ADMM to eps_abs = eps_rel = 1e-4 (relaxation alpha 1.0, termination checked every 4th
   iteration; warm-started, typically 4 iterations), then polishing: on the active set that
   ADMM found, one reduced KKT solve with iterative refinement gives the exact solution of
   that set (a tiny linear slack cost keeps the polish from being skipped). Where it
   succeeds (about 90 % of the steps) the first move equals an exact dense active-set
   solution to 1e-5 Nm or better.
2. Where the polish fails (a degenerate active set: at standstill, with the clutch torque
   at zero, a soft clutch-speed row and the slack bound active together), ADMM goes on from
   where it stopped (warm) to eps 1e-7 and that solution is used, within 3e-4 Nm of the
   exact one.

An OSQP outcome other than "solved", and non-finite step data, are a flagged fallback with a
status code (see `LaunchMpc`); a step never raises on its data.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp

from firmware_sim._frozen import quick_init
from firmware_sim.tcu.driveline_model import DrivelineParams
from firmware_sim.tcu.mpc_params import MpcParams, MpcPhase, MpcWeights, default_weights
from firmware_sim.tcu.mpc_qp import (
    N_INPUTS,
    CondensedQp,
    DenseQp,
    StepData,
    build_qp,
    step_data,
    step_vector,
)
from firmware_sim.values import QpStatus

__all__ = [
    "DenseQp",
    "LaunchMpc",
    "MpcParams",
    "MpcPhase",
    "MpcProblem",
    "MpcSolution",
    "MpcWeights",
    "QpStatus",
    "build_qp",
    "default_weights",
]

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


@quick_init
@dataclass(frozen=True)
class MpcProblem:
    """The data of one MPC solve: weights, state, previous input, load, reference, the
    bounds of the first engine-torque move and the input targets.

    What `LaunchMpc.solve` was given, kept for replays and benchmarks; starts_launch marks the
    first solve after a reset (a new launch).
    """

    weights: MpcWeights
    x0_rad_s: tuple[float, float]
    u_prev_nm: tuple[float, float]
    load_torque_nm: float
    reference_rad_s: np.ndarray | tuple[float, float]
    starts_launch: bool = False
    first_engine_bounds_nm: tuple[float, float] | None = None
    u_target_nm: np.ndarray | tuple[float, float] | None = None


@quick_init
@dataclass(frozen=True)
class MpcSolution:
    """One MPC step: the move to apply and how it was obtained.

    engine_torque_nm, clutch_torque_nm: the first move u(0), always within the hard bounds
        (10)-(11) and, whenever the bounds allow it, the rate limit (12).
    status: OPTIMAL, or the fallback's reason (INACCURATE_FALLBACK, INFEASIBLE_FALLBACK,
        ERROR: another OSQP outcome or non-finite step data).
    slack: eps in rad/s (soft-bound relaxation of the plan; for a fallback, the smallest eps
        that its held input would need; NaN when the data were not finite).
    iterations: OSQP ADMM iterations, of both stages (0 when OSQP did not run).
    plan_nm: the control-horizon moves flat, [T_e(0), T_fc(0), T_e(1), ...] in Nm.
    free_outputs_rad_s: (2P,) the outputs [w_e1, w_w1, ..., w_eP, w_wP] of (9) with the
        inputs at zero, Phi x0 + Gw T_w (NaN when the data were not finite); input_map: Gu,
        the outputs per Nm of the plan. The firmware needs neither: `predicted_outputs`
        ((P, 2) for the returned plan) and `planned_inputs` ((M, 2)) are made from them
        when first asked for.
    osqp_status: OSQP's status text; polished: OSQP's solution polishing succeeded (in the
        last stage run; a second stage runs only where the first one's polish failed).
    """

    engine_torque_nm: float
    clutch_torque_nm: float
    status: QpStatus
    slack: float
    iterations: int
    plan_nm: tuple[float, ...]
    free_outputs_rad_s: np.ndarray = field(repr=False)
    input_map: np.ndarray = field(repr=False, compare=False)
    osqp_status: str = ""
    polished: bool = False

    @property
    def fallback(self) -> bool:
        return self.status.is_fallback

    @functools.cached_property
    def planned_inputs(self) -> np.ndarray:
        """(M, 2) [T_e, T_fc] in Nm, the control-horizon moves."""
        return np.array(self.plan_nm, dtype=float).reshape(-1, N_INPUTS)

    @functools.cached_property
    def predicted_outputs(self) -> np.ndarray:
        """(P, 2) [w_e, w_w] in rad/s for the returned plan (NaN when the data were not
        finite): `CondensedQp.predict`'s values."""
        y = self.free_outputs_rad_s + self.input_map @ self.planned_inputs.ravel()
        return y.reshape(-1, 2)


class _Outcome(NamedTuple):
    """What a solve (both stages) gave: OSQP's status code and text of the last stage, the
    iterations of both, whether the last one was polished, the solution x (or None)."""

    status_val: int
    status: str
    iterations: int
    polished: bool
    x: np.ndarray | None


def _triu_pattern(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full upper-triangular CSC pattern (rows, cols, indptr), column-major."""
    rows, cols = [], []
    for j in range(n):
        for i in range(j + 1):
            rows.append(i)
            cols.append(j)
    indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
    return np.asarray(rows), np.asarray(cols), indptr


def _qp_status(status_val: int, z: list[float] | None, n: int) -> QpStatus:
    """The status code of an OSQP outcome (see QpStatus)."""
    if status_val == _OSQP_SOLVED:
        # Accuracy comes from the tight ADMM tolerances; a successful polish makes the
        # solution exact on its active set. A failed polish (typically a soft bound active
        # with a near-zero slack) leaves the ADMM solution, which is still within
        # tolerance, so it is accepted and reported as not polished.
        if z is None or len(z) != n or not all(map(math.isfinite, z)):
            return QpStatus.INACCURATE_FALLBACK
        return QpStatus.OPTIMAL
    if status_val in _OSQP_INACCURATE:
        return QpStatus.INACCURATE_FALLBACK
    if status_val in _OSQP_INFEASIBLE:
        return QpStatus.INFEASIBLE_FALLBACK
    return QpStatus.ERROR


class LaunchMpc:
    """One constrained MPC for the whole launch, built once on OSQP (see the module doc).

    `set_weights` switches the phase weights (rewrites OSQP's P values, same sparsity);
    `solve` updates q, l, u only and warm-starts from the previous solution. A failed or
    inaccurate solve, or non-finite data, returns a safe bounded fallback (the previous plan
    shifted, or else the previous input, projected onto the hard bounds and the rate limit)
    flagged in `status`.
    """

    def __init__(
        self,
        driveline: DrivelineParams | None = None,
        params: MpcParams | None = None,
        weights: MpcWeights | None = None,
    ) -> None:
        self.driveline = driveline if driveline is not None else DrivelineParams()
        self.params = params if params is not None else MpcParams()
        self._qp = CondensedQp(self.driveline, self.params)
        self._weights = weights if weights is not None else default_weights(MpcPhase.SLIP)
        self._maps = self._qp.cost_maps(self._weights)
        self._p_rows, self._p_cols, p_indptr = _triu_pattern(self._qp.n)
        self._solver = self._setup_osqp(p_indptr)
        self._osqp_infty = self._solver.constant("OSQP_INFTY")
        self._stack_maps()
        self._ext, self._settings_fast, self._settings_tight = self._stage_settings()
        prm = self.params
        self._two_stages = prm.osqp_polish and (prm.osqp_tight_eps_abs, prm.osqp_tight_eps_rel) != (
            prm.osqp_eps_abs,
            prm.osqp_eps_rel,
        )
        self._status_text: dict[int, str] = {}  # OSQP's status text per status value
        self._last_plan: tuple[float, ...] | None = None  # flat, Nm, the last optimal plan
        self._steps_since_plan = 0
        self._reset_warm_start = False

    def _setup_osqp(self, p_indptr: np.ndarray) -> osqp.OSQP:
        n, hessian = self._qp.n, self._maps.hessian
        p_mat = sp.csc_matrix(
            (hessian[self._p_rows, self._p_cols], self._p_rows, p_indptr), shape=(n, n)
        )
        # Vectors for a neutral start (idle, no torque); replaced at the first solve.
        f, lower, upper = self._qp.vectors(self._maps, np.zeros(self._qp.n_data))
        prm = self.params
        solver = osqp.OSQP()
        solver.setup(
            p_mat,
            f,
            sp.csc_matrix(self._qp.a_mat),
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
            alpha=prm.osqp_alpha,
            time_limit=prm.osqp_time_limit_s if prm.osqp_time_limit_s > 0 else 1e10,
        )
        return solver

    def _stage_settings(self) -> tuple[Any, Any, Any]:
        """(the osqp package's solver object, the settings of the first stage, those of the
        second stage) where the package's interface has a solver object, else (None, None,
        None). The second stage differs in the tolerances only (osqp_tight_eps_*)."""
        ext = getattr(self._solver, "_solver", None)
        fast = getattr(self._solver, "settings", None)
        if ext is None or fast is None or not hasattr(ext, "update_data_vec"):
            return None, None, None
        tight = type(fast)()
        for name in type(fast).__dict__:
            if not name.startswith("_"):
                setattr(tight, name, getattr(fast, name))
        tight.eps_abs = self.params.osqp_tight_eps_abs
        tight.eps_rel = self.params.osqp_tight_eps_rel
        return ext, fast, tight

    def _stack_maps(self) -> None:
        """l, u and the free response of a data vector d as one product: [l; u; y_free] =
        S d + s0 (S the bound and free-response maps stacked, s0 their constants, infinite
        bounds at OSQP's infinity; y_free = Phi x0 + Gw T_w of (9)); q = K d + f0 is a
        product of its own (stacked with the others, BLAS would round it differently). Each
        value is the one of `CondensedQp.vectors` and `predict` bit for bit."""
        qp, inf = self._qp, self._osqp_infty
        self._stack = np.vstack([qp.lower_map, qp.upper_map, qp.free_map])
        self._stack0 = np.concatenate(
            [np.maximum(qp.lower0, -inf), np.minimum(qp.upper0, inf), np.zeros(2 * qp.p)]
        )
        m = qp.n_rows
        self._q = np.empty(qp.n)
        self._vec = vec = np.empty(self._stack.shape[0])  # one step's, and views of its parts
        self._l, self._u, self._free = vec[:m], vec[m : 2 * m], vec[2 * m :]

    def _second_stage(self, status_val: int, status_polish: int) -> bool:
        """Whether a solve continues to the tight tolerances: solved, but not polished while
        polishing was asked for (a polished solution is exact on its active set already)."""
        return (
            status_polish != _OSQP_POLISH_SUCCESS
            and self._two_stages
            and status_val == _OSQP_SOLVED
        )

    def _solve_vectors(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> _Outcome:
        """OSQP with new q, l, u (bounds within OSQP's infinity), in two stages (module doc):
        at osqp_eps_* with polishing, and, when the polish fails, on from there (warm) to
        osqp_tight_eps_*. On the solver object of the osqp package's interface where it has
        one (the calls that `OSQP.update` and `OSQP.solve` make, without the result
        namespaces those build), else through that interface."""
        ext = self._ext
        if ext is None:
            return self._solve_vectors_interface(q, lower, upper)
        ext.update_data_vec(q, lower, upper)
        ext.solve()
        info = ext.info
        status_val, iterations = int(info.status_val), int(info.iter)
        if self._second_stage(status_val, int(info.status_polish)):
            ext.update_settings(self._settings_tight)
            ext.solve()
            ext.update_settings(self._settings_fast)
            info = ext.info
            status_val, iterations = int(info.status_val), iterations + int(info.iter)
        polished = int(info.status_polish) == _OSQP_POLISH_SUCCESS
        text = self._status_text.get(status_val)
        if text is None:
            text = self._status_text[status_val] = str(info.status)
        return _Outcome(status_val, text, iterations, polished, ext.solution.x)

    def _solve_vectors_interface(
        self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> _Outcome:
        """`_solve_vectors` through the osqp package's interface (`OSQP.update`, `solve`)."""
        solver, prm = self._solver, self.params
        solver.update(q=q, l=lower, u=upper)
        result = solver.solve(raise_error=False)
        info = result.info
        status_val, iterations = int(info.status_val), int(info.iter)
        if self._second_stage(status_val, int(info.status_polish)):
            solver.update_settings(eps_abs=prm.osqp_tight_eps_abs, eps_rel=prm.osqp_tight_eps_rel)
            result = solver.solve(raise_error=False)
            solver.update_settings(eps_abs=prm.osqp_eps_abs, eps_rel=prm.osqp_eps_rel)
            info = result.info
            status_val, iterations = int(info.status_val), iterations + int(info.iter)
        polished = int(info.status_polish) == _OSQP_POLISH_SUCCESS
        return _Outcome(status_val, str(info.status), iterations, polished, result.x)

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
        self._solver.update(Px=self._maps.hessian[self._p_rows, self._p_cols])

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
        reference: npt.ArrayLike,
        u_target: npt.ArrayLike | None = None,
        first_engine_bounds_nm: Sequence[float] | None = None,
    ) -> DenseQp:
        """The dense QP that `solve` would hand to OSQP for this data and the current weights
        (finite data only: raises ValueError naming a non-finite argument)."""
        step = step_data(
            self._qp.p,
            x0_rad_s,
            u_prev_nm,
            load_torque_nm,
            reference,
            u_target,
            first_engine_bounds_nm,
        )
        return self._qp.dense(self._maps, step)

    def solve(
        self,
        x0_rad_s: Sequence[float],
        u_prev_nm: Sequence[float],
        load_torque_nm: float,
        reference: npt.ArrayLike,
        u_target: npt.ArrayLike | None = None,
        first_engine_bounds_nm: Sequence[float] | None = None,
    ) -> MpcSolution:
        """One MPC step (9)-(15).

        x0_rad_s: measured (w_e, w_w). u_prev_nm: the input applied in the last step (T_e, T_fc),
        the origin of the rate limit (12) and of du_0. load_torque_nm: T_w, held over the
        horizon. reference: (w_e, w_w) held, or (P, 2) for y(1..P). u_target: (T_e, T_fc) held,
        or (P, 2) for u(0..P-1); None means zero (used only with a positive input weight).
        first_engine_bounds_nm: (low, high), a narrower range for the first engine move T_e(0)
        (the caller's limits on what it sends; it must meet u_prev +- 20 Nm, or the QP is
        infeasible and the fallback, held within it, runs); None: (10) only.
        A wrong shape raises ValueError (a programming error); non-finite values give the
        fallback with status ERROR.
        """
        data, lo, hi = step_vector(
            self._qp.p,
            x0_rad_s,
            u_prev_nm,
            load_torque_nm,
            reference,
            u_target,
            first_engine_bounds_nm,
        )
        return self.solve_data(data, lo, hi)

    def data_of(
        self,
        x0_rad_s: Sequence[float],
        u_prev_nm: Sequence[float],
        load_torque_nm: float,
        reference_flat: Sequence[float],
        target_flat: Sequence[float],
    ) -> np.ndarray:
        """The QP's data vector of one step from flat values (see `CondensedQp.data_of`): what
        `solve_data` takes, built once per step without the shape handling of `solve`."""
        return self._qp.data_of(x0_rad_s, load_torque_nm, reference_flat, target_flat, u_prev_nm)

    def trajectories_of(self, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(reference, u_target) of a data vector, (P, 2) each (views into it)."""
        lay, p_h = self._qp.layout, self._qp.p
        return data[lay.r].reshape(p_h, 2), data[lay.t].reshape(p_h, 2)

    def solve_data(
        self, data: np.ndarray, first_low_nm: float = -np.inf, first_high_nm: float = np.inf
    ) -> MpcSolution:
        """`solve` on the data vector d of the QP (`data_of`) and the first engine move's
        bounds (floats, +-inf: none): OSQP's set-up-once form, per step two matrix-vector
        products (q; l, u and the free response of the prediction), one update of OSQP's
        vectors and the solve (its second stage only where the polish fails)."""
        qp = self._qp
        # a non-finite datum makes d'd non-finite (finite: all finite); the full check only
        # where it is not (an overflow of finite data passes it)
        if not (math.isfinite(data.dot(data)) or np.isfinite(data).all()) or (
            math.isnan(first_low_nm) or math.isnan(first_high_nm)
        ):
            return self._bad_data(qp.step_of(data, first_low_nm, first_high_nm))
        maps = self._maps
        np.dot(maps.gradient_map, data, out=self._q)
        self._q += maps.gradient0
        np.dot(self._stack, data, out=self._vec)
        self._vec += self._stack0
        lower, upper = self._l, self._u
        lo, hi = first_low_nm / qp.s_u, first_high_nm / qp.s_u
        if lo > lower[0]:
            lower[0] = lo
        if hi < upper[0]:
            upper[0] = hi
        if self._reset_warm_start:
            self._solver.warm_start(x=np.zeros(qp.n), y=np.zeros(qp.n_rows))
            self._reset_warm_start = False
        out = self._solve_vectors(self._q, lower, upper)
        z = None if out.x is None else out.x.tolist()
        status = _qp_status(out.status_val, z, qp.n)
        up_e, up_c = data[-2:].tolist()
        if status is QpStatus.OPTIMAL:
            assert z is not None
            s_u = qp.s_u  # plan_matrix @ z: one entry s_u per row, a single product each
            plan = tuple(
                self._project_plan(
                    [s_u * v for v in z[: qp.n_u]], up_e, first_low_nm, first_high_nm
                )
            )
            slack = max(0.0, z[-1] * qp.s_e)
            self._last_plan = plan
            self._steps_since_plan = 0
        else:
            plan = tuple(self._fallback_plan((up_e, up_c), first_low_nm, first_high_nm))
            self._reset_warm_start = True
            predicted = self._free + qp.g_u @ np.array(plan)  # qp.predict's values
            slack = qp.min_slack(predicted.reshape(qp.p, 2))
        return MpcSolution(
            engine_torque_nm=plan[0],
            clutch_torque_nm=plan[1],
            status=status,
            slack=slack,
            iterations=out.iterations,
            plan_nm=plan,
            free_outputs_rad_s=self._free.copy(),
            input_map=qp.g_u,
            osqp_status=out.status,
            polished=out.polished,
        )

    def _bad_data(self, step: StepData) -> MpcSolution:
        """Non-finite data: OSQP does not run; the fallback plan from the finite part of u_prev
        (a non-finite entry counts as 0 Nm), status ERROR."""
        u_prev = np.where(np.isfinite(step.u_prev), step.u_prev, 0.0)
        bounds = step.first_engine_bounds
        lo, hi = np.where(np.isnan(bounds), [-np.inf, np.inf], bounds).tolist()
        plan = tuple(self._fallback_plan(tuple(u_prev.tolist()), lo, hi))
        self._reset_warm_start = True
        return MpcSolution(
            engine_torque_nm=plan[0],
            clutch_torque_nm=plan[1],
            status=QpStatus.ERROR,
            slack=float("nan"),
            iterations=0,
            plan_nm=plan,
            free_outputs_rad_s=np.full(2 * self._qp.p, np.nan),
            input_map=self._qp.g_u,
            osqp_status=f"not run: {step.non_finite()} not finite",
        )

    # -- safety ---------------------------------------------------------------------------

    def _project_plan(
        self, plan_flat: list[float], prev_te: float, first_lo: float, first_hi: float
    ) -> list[float]:
        """Clip a plan (flat [T_e0, T_fc0, T_e1, ...] in Nm) onto the hard bounds and the rate
        limit along the horizon from the previous engine torque prev_te (the first engine move
        also onto [first_lo, first_hi]); returns it flat.

        For an optimal OSQP solution this only removes round-off (<= the solver tolerance);
        for a fallback it is what makes the input safe. If the previous engine torque lies
        farther outside the bounds than one rate step, the bounds win over the rate limit (the
        move goes to the nearest bound); first_bounds win over both for the first move.
        """
        prm = self.params
        te_min, te_max = prm.engine_torque_min_nm, prm.engine_torque_max_nm
        tc_min, tc_max = prm.clutch_torque_min_nm, prm.clutch_torque_max_nm
        d = prm.engine_torque_rate_max_nm_per_step
        out: list[float] = []
        # min(max(v, lo), hi) written as comparisons (the same values, NaN included)
        for i in range(0, len(plan_flat), 2):
            lo, hi = prev_te - d, prev_te + d
            lo = lo if lo > te_min else te_min  # max(te_min, prev_te - d)
            hi = hi if hi < te_max else te_max  # min(te_max, prev_te + d)
            if lo > hi:  # rate window outside the bounds: the bound nearest to prev_te
                lo = hi = min(max(prev_te, te_min), te_max)
            te = plan_flat[i]
            te = lo if lo > te else te
            te = hi if hi < te else te
            if i == 0:
                te = first_lo if first_lo > te else te
                te = first_hi if first_hi < te else te
            tc = plan_flat[i + 1]
            tc = tc_min if tc_min > tc else tc
            out += (te, tc_max if tc_max < tc else tc)
            prev_te = te
        return out

    def _fallback_plan(
        self, u_prev: tuple[float, float], first_lo: float, first_hi: float
    ) -> list[float]:
        """Previous optimal plan shifted by the steps since it was computed (last move held),
        or the previous input held; projected onto the hard constraints (flat)."""
        m_h = self._qp.m
        if self._last_plan is not None:
            self._steps_since_plan += 1
            k = self._steps_since_plan
            candidate: list[float] = []
            for j in range(m_h):
                i = min(k + j, m_h - 1)
                candidate += self._last_plan[2 * i : 2 * i + 2]
        else:
            candidate = list(u_prev) * m_h
        return self._project_plan(candidate, u_prev[0], first_lo, first_hi)
