"""Clutch-torque estimation from engine torque and engine speed, equation (16b).

The engine side of the driveline (4) is J_ef dw_e/dt = T_e - b_e w_e - T_fc, so

    T_fc_hat = T_e - b_e w_e - J_ef dw_e/dt                                        (16b)

`plain_clutch_torque_nm` is that form with a backward difference, kept for comparison: with a
speed sensor of noise sigma it has a noise of about sqrt(2) J_ef sigma / dt (28 sigma Nm at
J_ef = 0.2 kg m^2, dt = 10 ms), which is why the raw derivative is useless.

`ClutchTorqueKalman` is a linear Kalman filter on (4) with the clutch torque as a state:

    x = [w_e, T_fc]            (TorqueModel.RANDOM_WALK: T_fc_{k+1} = T_fc_k + v_k), or
    x = [w_e, T_fc, dT_fc/dt]  (TorqueModel.RANDOM_RAMP: the rate is a random walk, so ramps
                                of the launch are tracked without lag),

discretised exactly (matrix exponential) with the engine torque as a zero-order-hold input:
the ECU reports at t_k the actual torque it applies over [t_k, t_k+1], so the torque passed
with the speed sample w_e(t_k) drives the prediction to t_k+1. The measured output is w_e.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from firmware_sim._checks import require, require_non_negative, require_positive
from firmware_sim.tcu.driveline_model import DrivelineParams

__all__ = [
    "EstimatorParams",
    "TorqueModel",
    "ClutchTorqueEstimate",
    "ClutchTorqueKalman",
    "plain_clutch_torque_nm",
]


class TorqueModel(enum.Enum):
    """Stochastic model of the clutch torque inside the Kalman filter."""

    RANDOM_WALK = "random_walk"  # states [w_e, T_fc]
    RANDOM_RAMP = "random_ramp"  # states [w_e, T_fc, dT_fc/dt]


@dataclass(frozen=True)
class EstimatorParams:
    """Parameters of the clutch-torque estimators.

    inertia_kg_m2: engine + flywheel inertia J_ef (6) (default: the nominal driveline's).
    damping_nm_s_rad: engine viscous damping b_e (default: the nominal driveline's).
    dt_s: sample time of the engine speed and torque (one CAN frame).
    speed_noise_std_rad_s: standard deviation of the engine-speed measurement noise (the
        default matches the rig's crank-speed sensor, hil.plant NoiseParams).
    torque_rw_std_nm: RANDOM_WALK: standard deviation of the clutch-torque change per sample.
    torque_rate_rw_std_nm_s: RANDOM_RAMP: standard deviation of the change of the clutch-
        torque rate per sample [Nm/s].
    speed_process_std_rad_s: model error of (4) per sample (unmodelled torques) on w_e.
    model: which clutch-torque model the filter uses.
    initial_torque_std_nm: prior standard deviation of T_fc at (re)start.
    initial_rate_std_nm_s: prior standard deviation of dT_fc/dt at (re)start (RANDOM_RAMP).
    """

    inertia_kg_m2: float = DrivelineParams.j_ef_kg_m2
    damping_nm_s_rad: float = DrivelineParams.b_e_nm_s_rad
    dt_s: float = 0.01
    speed_noise_std_rad_s: float = 0.5
    torque_rw_std_nm: float = 1.0
    torque_rate_rw_std_nm_s: float = 20.0
    speed_process_std_rad_s: float = 0.005
    model: TorqueModel = TorqueModel.RANDOM_RAMP
    initial_torque_std_nm: float = 50.0
    initial_rate_std_nm_s: float = 200.0

    def __post_init__(self) -> None:
        require_positive("inertia_kg_m2", self.inertia_kg_m2)
        require_non_negative("damping_nm_s_rad", self.damping_nm_s_rad)
        require_positive("dt_s", self.dt_s)
        require_positive("speed_noise_std_rad_s", self.speed_noise_std_rad_s)
        require_non_negative("torque_rw_std_nm", self.torque_rw_std_nm)
        require_non_negative("torque_rate_rw_std_nm_s", self.torque_rate_rw_std_nm_s)
        require_non_negative("speed_process_std_rad_s", self.speed_process_std_rad_s)
        require_positive("initial_torque_std_nm", self.initial_torque_std_nm)
        require_positive("initial_rate_std_nm_s", self.initial_rate_std_nm_s)
        require(isinstance(self.model, TorqueModel), "model", self.model, "be a TorqueModel")


@dataclass(frozen=True)
class ClutchTorqueEstimate:
    """Output of the estimator at one sample t_k.

    torque_nm: estimated clutch torque T_fc [Nm]; speed_rad_s: filtered engine speed [rad/s];
    torque_std_nm: the filter's standard deviation of the torque estimate [Nm].
    """

    torque_nm: float
    speed_rad_s: float
    torque_std_nm: float


def plain_clutch_torque_nm(
    engine_torque_nm: ArrayLike,
    engine_speed_rad_s: ArrayLike,
    prev_speed_rad_s: ArrayLike,
    p: EstimatorParams,
) -> NDArray[np.float64] | float:
    """The paper's plain estimate (16b) with a backward difference [Nm].

    T_fc_hat(t_k) = T_e - b_e w_e(t_k) - J_ef (w_e(t_k) - w_e(t_k-1)) / dt.
    engine_torque_nm is the torque applied over [t_k-1, t_k], i.e. the value the ECU reported
    at t_k-1. Vectorised (numpy broadcasting); returns a float for scalar inputs.
    """
    te = np.asarray(engine_torque_nm, dtype=np.float64)
    w = np.asarray(engine_speed_rad_s, dtype=np.float64)
    w_prev = np.asarray(prev_speed_rad_s, dtype=np.float64)
    out = te - p.damping_nm_s_rad * w - p.inertia_kg_m2 * (w - w_prev) / p.dt_s
    return float(out) if out.ndim == 0 else out


def _discretise(p: EstimatorParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of (4) with the torque model: returns (A_d, B_d, Q_d)."""
    j, b, dt = p.inertia_kg_m2, p.damping_nm_s_rad, p.dt_s
    if p.model is TorqueModel.RANDOM_WALK:
        a_c = np.array([[-b / j, -1.0 / j], [0.0, 0.0]])
        b_c = np.array([[1.0 / j], [0.0]])
    else:
        a_c = np.array([[-b / j, -1.0 / j, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
        b_c = np.array([[1.0 / j], [0.0], [0.0]])
    n = a_c.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a_c
    aug[:n, n:] = b_c
    phi = scipy.linalg.expm(aug * dt)
    a_d, b_d = phi[:n, :n], phi[:n, n]
    if p.model is TorqueModel.RANDOM_WALK:
        q = np.diag([p.speed_process_std_rad_s**2, p.torque_rw_std_nm**2])
    else:
        # Discrete white-noise "acceleration" on the torque: the rate changes by a per sample,
        # the torque by a dt / 2 (the rate change acts over half the frame on average).
        g = np.array([0.0, 0.5 * dt, 1.0])
        q = np.outer(g, g) * p.torque_rate_rw_std_nm_s**2
        q[0, 0] += p.speed_process_std_rad_s**2
    return a_d, b_d, q


class ClutchTorqueKalman:
    """Kalman filter for the clutch torque on the engine-side model (4).

    Call `update(engine_torque_nm, engine_speed_rad_s)` once per sample t_k with the speed
    measured at t_k and the engine torque reported at t_k (applied over [t_k, t_k+1]). The
    first call after construction or `reset()` initialises the state from that sample (speed
    as measured, clutch torque T_e - b_e w_e unless given to `reset`).
    """

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = EstimatorParams() if params is None else params
        self._a, self._b, self._q = _discretise(self.params)
        self._n = self._a.shape[0]
        self._r = self.params.speed_noise_std_rad_s**2
        self._x: np.ndarray | None = None
        self._p = np.zeros((self._n, self._n))
        self._init_torque_nm: float | None = None

    @property
    def initialised(self) -> bool:
        """False until the first sample after construction or reset() has arrived."""
        return self._x is not None

    def reset(self, torque_nm: float | None = None) -> None:
        """Forget the state; the next update() re-initialises from its sample.

        torque_nm: the clutch torque to start from (e.g. 0 with the clutch open); None starts
        from the equilibrium T_e - b_e w_e of the first sample.
        """
        if torque_nm is not None and not math.isfinite(torque_nm):
            raise ValueError(f"torque_nm must be finite or None, got {torque_nm!r}")
        self._x = None
        self._init_torque_nm = torque_nm

    def _initialise(self, engine_torque_nm: float, speed: float) -> None:
        p = self.params
        torque0 = (
            engine_torque_nm - p.damping_nm_s_rad * speed
            if self._init_torque_nm is None
            else self._init_torque_nm
        )
        x = np.zeros(self._n)
        x[0], x[1] = speed, torque0
        diag = [p.speed_noise_std_rad_s**2, p.initial_torque_std_nm**2]
        if self._n == 3:
            diag.append(p.initial_rate_std_nm_s**2)
        self._x = x
        self._p = np.diag(diag)

    def update(self, engine_torque_nm: float, engine_speed_rad_s: float) -> ClutchTorqueEstimate:
        """Fuse the speed sample w_e(t_k), then predict to t_k+1 with T_e over [t_k, t_k+1]."""
        if not math.isfinite(engine_torque_nm):
            raise ValueError(f"engine_torque_nm must be finite, got {engine_torque_nm!r}")
        if not math.isfinite(engine_speed_rad_s):
            raise ValueError(f"engine_speed_rad_s must be finite, got {engine_speed_rad_s!r}")
        if self._x is None:
            self._initialise(engine_torque_nm, engine_speed_rad_s)
            x, p_cov = self._x, self._p
        else:
            x, p_cov = self._x, self._p
            innovation = engine_speed_rad_s - x[0]
            s = p_cov[0, 0] + self._r
            k = p_cov[:, 0] / s
            x = x + k * innovation
            # Scalar measurement of the first state: P - K H P, symmetrised.
            p_cov = p_cov - np.outer(k, p_cov[0])
            p_cov = 0.5 * (p_cov + p_cov.T)
        estimate = ClutchTorqueEstimate(
            torque_nm=float(x[1]),
            speed_rad_s=float(x[0]),
            torque_std_nm=float(math.sqrt(max(p_cov[1, 1], 0.0))),
        )
        self._x = self._a @ x + self._b * engine_torque_nm
        self._p = self._a @ p_cov @ self._a.T + self._q
        return estimate
