"""Parameters and weights of the launch MPC of the paper, equations (9)-(15).

`MpcParams`: horizons, the constraints (10)-(14), the slack weight and the OSQP settings;
`MpcWeights`: the diagonals of W_y, W_u, W_du of the cost (15) and the lock-up terms;
`MpcPhase` and `default_weights`: the phases the TCU runs the MPC in (slip and lock-up; the
MPC does not run once the clutch is engaged) with their starting weights. What the QP of
`firmware_sim.tcu.mpc_qp` is built from and what `firmware_sim.tcu.mpc.LaunchMpc` solves.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware_sim._checks import (
    require,
    require_below,
    require_count,
    require_finite,
    require_non_negative,
    require_positive,
    require_ranges,
    with_ranges,
)
from firmware_sim.timebase import STEP_S

__all__ = ["MpcParams", "MpcPhase", "MpcWeights", "default_weights"]

_POSITIVE = (
    "dt_s",
    "engine_torque_rate_max_nm_per_step",
    "slack_weight",
    "input_scale_nm",
    "slack_scale_rad_s",
    "soft_row_scale_s_rad",
    "osqp_rho",
    "osqp_eps_abs",
    "osqp_eps_rel",
    "osqp_tight_eps_abs",
    "osqp_tight_eps_rel",
)
_FINITE = (
    "engine_torque_min_nm",
    "engine_torque_max_nm",
    "clutch_torque_min_nm",
    "clutch_torque_max_nm",
    "engine_speed_min_rad_s",
    "engine_speed_max_rad_s",
    "clutch_speed_min_rad_s",
)
_COUNTS = {
    "prediction_horizon": 1,
    "control_horizon": 1,
    "osqp_max_iter": 1,
    "osqp_check_termination": 1,
    "osqp_adaptive_rho_interval": 1,
    "osqp_polish_refine_iter": 0,
    "osqp_scaling": 0,
}


def _pair(name: str, value: Sequence[float], *, non_negative: bool = False) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    ok = arr.shape == (2,) and bool(np.all(np.isfinite(arr)))
    require(ok, name, value, "be two finite numbers")
    require(not (non_negative and np.any(arr < 0.0)), name, value, "be non-negative")
    return float(arr[0]), float(arr[1])


@with_ranges(
    {
        "dt_s": (0.001, 0.1),
        "prediction_horizon": (1, 100),
        "control_horizon": (1, 100),
        "engine_torque_min_nm": (-1000.0, 0.0),
        "engine_torque_max_nm": (10.0, 5000.0),
        "clutch_torque_min_nm": (0.0, 1000.0),
        "clutch_torque_max_nm": (10.0, 20_000.0),
        "engine_torque_rate_max_nm_per_step": (0.1, 5000.0),
        "engine_speed_min_rad_s": (0.0, 300.0),
        "engine_speed_max_rad_s": (50.0, 1500.0),
        "clutch_speed_min_rad_s": (-100.0, 100.0),
        "osqp_max_iter": (1, 1_000_000),
        "osqp_time_limit_s": (0.0, 1.0),
        "osqp_alpha": (0.01, 1.99),
    }
)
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
    osqp_*: OSQP settings, chosen by measurement (docs/qp-solver.md; the two stages in
    `firmware_sim.tcu.mpc`'s module doc): a solve runs to osqp_eps_abs/rel and is polished;
    only when the polish fails does it go on, warm, to osqp_tight_eps_abs/rel (at most
    osqp_eps_*; equal to them: no second stage). osqp_alpha is OSQP's relaxation.
    osqp_time_limit_s = 0 disables the time limit and the fixed osqp_adaptive_rho_interval
    replaces OSQP's timing-based choice, so runs are reproducible. osqp_max_iter bounds each
    stage (about 1 us per iteration here).
    """

    dt_s: float = STEP_S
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
    osqp_alpha: float = 1.0
    osqp_eps_abs: float = 1e-4
    osqp_eps_rel: float = 1e-4
    osqp_tight_eps_abs: float = 1e-7
    osqp_tight_eps_rel: float = 1e-7
    osqp_max_iter: int = 4000
    osqp_polish: bool = True
    osqp_polish_refine_iter: int = 5
    osqp_check_termination: int = 4
    osqp_adaptive_rho_interval: int = 50
    osqp_scaling: int = 1
    osqp_time_limit_s: float = 0.0

    def __post_init__(self) -> None:
        for name in _POSITIVE:
            require_positive(name, getattr(self, name))
        for name in _FINITE:
            require_finite(name, getattr(self, name))
        require_non_negative("slack_linear_weight", self.slack_linear_weight)
        require_non_negative("osqp_time_limit_s", self.osqp_time_limit_s)
        for name, minimum in _COUNTS.items():
            require_count(name, getattr(self, name), minimum)
        for stage in ("abs", "rel"):
            require_below(
                f"osqp_tight_eps_{stage}",
                getattr(self, f"osqp_tight_eps_{stage}"),
                f"osqp_eps_{stage}",
                getattr(self, f"osqp_eps_{stage}"),
                strict=False,
            )
        require_below(
            "control_horizon",
            self.control_horizon,
            "prediction_horizon",
            self.prediction_horizon,
            strict=False,
        )
        for low, high in (
            ("engine_torque_min_nm", "engine_torque_max_nm"),
            ("clutch_torque_min_nm", "clutch_torque_max_nm"),
            ("engine_speed_min_rad_s", "engine_speed_max_rad_s"),
        ):
            require_below(low, getattr(self, low), high, getattr(self, high))
        require_ranges(self, qualified=False)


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
            require(
                self.input[i] > 0.0 or self.input_rate[i] > 0.0,
                f"input[{i}] or input_rate[{i}] ({label})",
                {"input": self.input, "input_rate": self.input_rate},
                "be positive",
            )


class MpcPhase(enum.IntEnum):
    """Launch phases with their own weights (one controller, time-varying weights).

    The TCU runs the MPC in these two phases only (its LAUNCH and LOCKUP states): once the
    clutch is locked, the slip-phase model (4)-(5) no longer holds.
    """

    SLIP = 0
    LOCKUP = 1


def default_weights(phase: MpcPhase) -> MpcWeights:
    """Starting weights per phase.

    SLIP: MATLAB defaults, track the engine- and wheel-speed references.
    LOCKUP: slip speed and its rate weighted heavily so both reach zero together (no lurch),
        clutch-torque moves damped.
    """
    phase = MpcPhase(phase)
    if phase is MpcPhase.SLIP:
        return MpcWeights(output=(1.0, 1.0), input=(0.0, 0.0), input_rate=(0.1, 0.1))
    return MpcWeights(
        output=(0.2, 1.0),
        input=(0.0, 0.0),
        input_rate=(0.1, 0.2),
        slip_speed=3.0,
        slip_speed_rate=10.0,
    )
