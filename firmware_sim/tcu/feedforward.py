"""Input feed-forward of the launch MPC: the torques that make the nominal model follow the plan.

The launch plan (`firmware_sim.tcu.references.LaunchPlan`) gives the engine- and clutch-speed
references and their rates. The slip-phase model (4)-(5), x' = A x + B u + B_w T_w with
x = [w_e, w_w] and u = [T_e, T_fc], has an invertible input matrix B, so along the plan

    u_ff = B^-1 (x_ref' - A x_ref - B_w T_w)

is the input that keeps the model exactly on the references: T_fc_ff accelerates the vehicle as
planned against the load, T_e_ff = T_fc_ff + b_e w_e_ref + J_ef w_e_ref' the engine with it.
The MPC takes it as the target u_target of its input weights W_u (15): with a small W_u the MPC
follows the plan's own torque profile - as smooth as the plan, which is what limits the jerk -
and its output weights correct the tracking errors. At lock-up the plan's slip and slip rate
reach zero together, so the feed-forward's engine acceleration equals the clutch's: the
no-lurch condition is in the targets too. (This project's addition; the paper's MPC has
u_target = 0 and W_u = 0.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from firmware_sim.tcu.driveline_model import DrivelineParams, continuous_matrices
from firmware_sim.tcu.mpc_params import MpcParams
from firmware_sim.tcu.references import LaunchPlan

__all__ = ["InputFeedForward"]


class InputFeedForward:
    """u_ff along a launch plan for the nominal driveline (see the module doc)."""

    def __init__(self, driveline: DrivelineParams, limits: MpcParams) -> None:
        a_c, b_c = continuous_matrices(driveline)
        self._a = a_c
        self._b_inv = np.linalg.inv(b_c[:, :2])
        self._b_w = b_c[:, 2]
        self._ratio = driveline.total_ratio
        self._lo = np.array([limits.engine_torque_min_nm, limits.clutch_torque_min_nm])
        self._hi = np.array([limits.engine_torque_max_nm, limits.clutch_torque_max_nm])
        # the scalar form (`targets_flat`): A's and B_w's entries as floats (A of (4)-(5) is
        # diagonal: its off-diagonal products are exact zeros in numpy's products too)
        (a_ee, a_ew), (a_we, a_ww) = a_c.tolist()
        self._a_values = (a_ee, a_ew, a_we, a_ww)
        self._b_w_values = tuple(self._b_w.tolist())
        self._lo_values = tuple(self._lo.tolist())
        self._hi_values = tuple(self._hi.tolist())

    def targets(self, plan: LaunchPlan, time_s: ArrayLike, load_torque_nm: float) -> np.ndarray:
        """(len(time_s), 2) [T_e, T_fc] in Nm at TCU times time_s with the load T_w held,
        clipped to the bounds (10)-(11)."""
        return self.targets_of(*plan.references_and_rates(time_s), load_torque_nm)

    def targets_of(
        self,
        r_e: np.ndarray,
        r_c: np.ndarray,
        d_e: np.ndarray,
        d_c: np.ndarray,
        load_torque_nm: float,
    ) -> np.ndarray:
        """`targets` from the plan's references and rates at those times
        (`LaunchPlan.references_and_rates`)."""
        x_ref = np.vstack([r_e, r_c / self._ratio])
        x_dot = np.vstack([d_e, d_c / self._ratio])
        rhs = x_dot - self._a @ x_ref - self._b_w[:, np.newaxis] * load_torque_nm
        u = (self._b_inv @ rhs).T
        return np.minimum(np.maximum(u, self._lo), self._hi)  # np.clip, less overhead

    def targets_flat(
        self, samples: Sequence[tuple[float, float, float, float]], load_torque_nm: float
    ) -> list[float]:
        """`targets_of` for the plan's `LaunchPlan.samples` (w_e, w_c, their rates) at each
        time, as the flat list [T_e, T_fc, T_e, T_fc, ...] (the MPC's data layout).

        rhs = x_ref' - A x_ref - B_w T_w in scalar arithmetic (A diagonal: its products are
        single products, as in numpy's); B^-1 rhs stays numpy's product (a dot product of two
        terms, rounded as numpy's matrix product rounds it); the clip to (10)-(11) scalar."""
        a_ee, a_ew, a_we, a_ww = self._a_values
        bw_e, bw_w = self._b_w_values
        ratio = self._ratio
        load_e, load_w = bw_e * load_torque_nm, bw_w * load_torque_nm
        rhs_e, rhs_w = [], []
        for r_e, r_c, d_e, d_c in samples:
            x_w = r_c / ratio
            rhs_e.append(d_e - (a_ee * r_e + a_ew * x_w) - load_e)
            rhs_w.append(d_c / ratio - (a_we * r_e + a_ww * x_w) - load_w)
        u_e, u_c = (self._b_inv @ np.array([rhs_e, rhs_w])).tolist()
        (lo_e, lo_c), (hi_e, hi_c) = self._lo_values, self._hi_values
        out = []
        for te, tc in zip(u_e, u_c, strict=True):
            # np.minimum(np.maximum(u, lo), hi) written out (NaN kept)
            te = lo_e if lo_e > te else te
            tc = lo_c if lo_c > tc else tc
            out.append(hi_e if hi_e < te else te)
            out.append(hi_c if hi_c < tc else tc)
        return out
