"""Clutch-torque estimation from engine torque and engine speed, equation (16b).

The engine side of the driveline (4) is J_ef dw_e/dt = T_e - b_e w_e - T_fc, so

    T_fc_hat = T_e - b_e w_e - J_ef dw_e/dt                                        (16b)

`plain_clutch_torque_nm` is that form with a backward difference, kept for comparison: with a
speed sensor of noise sigma it has a noise of about sqrt(2) J_ef sigma / dt (5.7 Nm at the rig's
sigma = 0.2 rad/s, J_ef = 0.2 kg m^2, dt = 10 ms), which is why the raw derivative is useless.

`ClutchTorqueKalman` is a linear Kalman filter on (4) with the clutch torque as a state; the
measured output is w_e, the ECU's actual engine torque a known input (it reports at t_k the
torque it applies over [t_k, t_k+1]). Three models of the clutch torque:

- TorqueModel.FRAME_MEAN (the default): the delay-aware form of (16b). A speed sample w_e(t_k)
  carries the clutch torque *averaged over the frame it closes*, [t_k-1, t_k], and nothing
  newer, so that mean is the state: x = [w_e, Tm, r] with Tm_k the mean clutch torque over
  [t_k-1, t_k] and r its change per frame (a random walk), and

      Tm_k+1 = Tm_k + r_k + u_k + v_k,    w_e,k+1 = a w_e,k + g (T_e,k - Tm_k+1)

  (a = exp(-b_e dt / J_ef), g = (1 - a) / b_e: (4) over one frame). u_k is a known change of
  the clutch torque from frame k to k+1: the TCU's own clutch command through the actuator and
  the clutch map (`firmware_sim.tcu.clutch_dynamics`), so the filter does not wait for the speed
  to show a grip it has commanded; 0 when not given. The increment's own error (a kiss-point
  still off, the map) is white noise of std increment_error_fraction |u_k| on v_k. The estimate
  at t_k is the mean over the frame that ends at t_k, which is what the plant's truth
  (HIL_Truth.TrueClutchTorque) reports too: no lag between the two.
- TorqueModel.RANDOM_WALK: x = [w_e, T_fc], T_fc_k+1 = T_fc_k + v_k, T_fc held over the frame
  (zero-order hold) after the sample;
- TorqueModel.RANDOM_RAMP: x = [w_e, T_fc, dT_fc/dt], the rate a random walk (the paper-era
  baseline of this project: it smooths the speed's noise but its estimate is the torque at t_k
  as if held over the next frame, i.e. half a frame ahead of what a sample can tell, and its
  smoothing lags the grip by 1-2 frames).

The discretisation is exact (matrix exponential) with the engine torque as a zero-order-hold
input.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_sim._checks import require, require_non_negative, require_positive
from firmware_sim._frozen import quick_init
from firmware_sim.tcu.driveline_model import DrivelineParams
from firmware_sim.tcu.kalman_update import (
    fuse_first_state_values,
    propagate_values,
    upper_rows,
)
from firmware_sim.timebase import STEP_S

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
    FRAME_MEAN = "frame_mean"  # states [w_e, mean T_fc over the last frame, its change per frame]


@dataclass(frozen=True)
class EstimatorParams:
    """Parameters of the clutch-torque estimators.

    inertia_kg_m2: engine + flywheel inertia J_ef (6) (default: the nominal driveline's).
    damping_nm_s_rad: engine viscous damping b_e (default: the nominal driveline's).
    dt_s: sample time of the engine speed and torque (one CAN frame).
    speed_noise_std_rad_s: standard deviation of the engine-speed measurement noise (the
        default matches the rig's crank-speed sensor, hil.plant NoiseParams).
    torque_rw_std_nm: RANDOM_WALK: standard deviation of the clutch-torque change per sample;
        FRAME_MEAN: of the frame mean's change besides its rate and the known increment.
    torque_rate_rw_std_nm_s: RANDOM_RAMP: standard deviation of the change of the clutch-
        torque rate per sample [Nm/s]; FRAME_MEAN: of the change of the frame mean's change
        per frame, divided by dt (so in Nm/s too).
    increment_error_fraction: FRAME_MEAN: standard deviation of the known increment's error
        as a fraction of the increment.
    speed_process_std_rad_s: model error of (4) per sample (unmodelled torques) on w_e.
    model: which clutch-torque model the filter uses.
    initial_torque_std_nm: prior standard deviation of T_fc at (re)start.
    initial_rate_std_nm_s: prior standard deviation of dT_fc/dt at (re)start (RANDOM_RAMP,
        FRAME_MEAN).
    """

    inertia_kg_m2: float = DrivelineParams.j_ef_kg_m2
    damping_nm_s_rad: float = DrivelineParams.b_e_nm_s_rad
    dt_s: float = STEP_S
    speed_noise_std_rad_s: float = 0.2
    torque_rw_std_nm: float = 0.0
    torque_rate_rw_std_nm_s: float = 40.0
    increment_error_fraction: float = 0.5
    speed_process_std_rad_s: float = 0.005
    model: TorqueModel = TorqueModel.FRAME_MEAN
    initial_torque_std_nm: float = 50.0
    initial_rate_std_nm_s: float = 200.0

    def __post_init__(self) -> None:
        require_positive("inertia_kg_m2", self.inertia_kg_m2)
        require_non_negative("damping_nm_s_rad", self.damping_nm_s_rad)
        require_positive("dt_s", self.dt_s)
        require_positive("speed_noise_std_rad_s", self.speed_noise_std_rad_s)
        require_non_negative("torque_rw_std_nm", self.torque_rw_std_nm)
        require_non_negative("torque_rate_rw_std_nm_s", self.torque_rate_rw_std_nm_s)
        require_non_negative("increment_error_fraction", self.increment_error_fraction)
        require_non_negative("speed_process_std_rad_s", self.speed_process_std_rad_s)
        require_positive("initial_torque_std_nm", self.initial_torque_std_nm)
        require_positive("initial_rate_std_nm_s", self.initial_rate_std_nm_s)
        require(isinstance(self.model, TorqueModel), "model", self.model, "be a TorqueModel")


@quick_init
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
    """Exact ZOH discretisation of (4) with the torque model: returns (A_d, B_d, Q_d).

    FRAME_MEAN: Q_d is the part without the increment's error (see `_frame_mean_noise`)."""
    j, b, dt = p.inertia_kg_m2, p.damping_nm_s_rad, p.dt_s
    if p.model is TorqueModel.FRAME_MEAN:
        a = math.exp(-b * dt / j)
        g = dt / j if b == 0.0 else -math.expm1(-b * dt / j) / b
        a_d = np.array([[a, -g, -g], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
        b_d = np.array([g, 0.0, 0.0])
        q = _frame_mean_noise(p, p.torque_rw_std_nm, g)
        q[0, 0] += p.speed_process_std_rad_s**2
        return a_d, b_d, q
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
    import scipy.linalg  # here only: see driveline_model.discretize

    phi = scipy.linalg.expm(aug * dt)
    a_d, b_d = phi[:n, :n], phi[:n, n]
    if p.model is TorqueModel.RANDOM_WALK:
        q = np.diag([p.speed_process_std_rad_s**2, p.torque_rw_std_nm**2])
    else:
        # Discrete white-noise "acceleration" on the torque: the rate changes by a per sample,
        # the torque by a dt / 2 (the rate change acts over half the frame on average).
        g_rate = np.array([0.0, 0.5 * dt, 1.0])
        q = np.outer(g_rate, g_rate) * p.torque_rate_rw_std_nm_s**2
        q[0, 0] += p.speed_process_std_rad_s**2
    return a_d, b_d, q


def _frame_mean_noise(p: EstimatorParams, torque_std_nm: float, g: float) -> np.ndarray:
    """FRAME_MEAN process noise: v (std torque_std_nm) on the frame mean, w (std
    torque_rate_rw_std_nm_s dt) on its change; the new mean enters the speed's step, so both
    reach w_e through -g (the speed and the torque noise are correlated)."""
    shape = np.array([[-g, -g], [1.0, 1.0], [0.0, 1.0]])
    stds = np.array([torque_std_nm, p.torque_rate_rw_std_nm_s * p.dt_s])
    return (shape * stds**2) @ shape.T


class ClutchTorqueKalman:
    """Kalman filter for the clutch torque on the engine-side model (4).

    Call `update(engine_torque_nm, engine_speed_rad_s)` once per sample t_k with the speed
    measured at t_k and the engine torque reported at t_k (applied over [t_k, t_k+1]); it fuses
    the sample and returns the estimate at t_k. The prediction to t_k+1 uses that engine torque
    and, with FRAME_MEAN, the clutch-torque increment of the next frame if `set_increment` gave
    one before the next update (the TCU knows it only once its clutch command of step k is
    out). The first call after construction or `reset()` initialises the state from that
    sample (speed as measured, clutch torque T_e - b_e w_e unless given to `reset`).
    """

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = EstimatorParams() if params is None else params
        self._a, self._b, self._q = _discretise(self.params)
        self._n = self._a.shape[0]
        self._r = self.params.speed_noise_std_rad_s**2
        self._frame_mean = self.params.model is TorqueModel.FRAME_MEAN
        g = -self._a[0, 1]
        self._increment_gain = np.array([-g, 1.0, 0.0]) if self._frame_mean else None
        self._b_values = self._b.tolist()
        self._increment_gain_values = (
            None if self._increment_gain is None else self._increment_gain.tolist()
        )
        # the time update in Python floats (`propagate_values`): A and Q by rows; the
        # increment's error of `_frame_mean_noise` as e^2 S0 + S1 with its constant parts
        self._a_rows = upper_rows(self._a)
        self._q_rows = self._q.tolist()
        shape = [(-g, -g), (1.0, 1.0), (0.0, 1.0)]
        rate_std = self.params.torque_rate_rw_std_nm_s * self.params.dt_s
        rate_var = rate_std * rate_std
        upper = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
        self._noise_e_upper = tuple(shape[i][0] * shape[j][0] for i, j in upper)
        self._noise_rate_upper = tuple(shape[i][1] * rate_var * shape[j][1] for i, j in upper)
        self._x: list[float] | None = None
        self._p: list[list[float]] = [[0.0] * self._n for _ in range(self._n)]
        self._init_torque_nm: float | None = None
        self._engine_torque_nm = 0.0  # the input over the frame after the last sample
        self._increment_nm = 0.0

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
        self._increment_nm = 0.0

    def set_speed_noise(self, std_rad_s: float) -> None:
        """The engine-speed sensor's noise to fuse the samples at from now on (measured online,
        `firmware_sim.tcu.noise`; the parameter's value until then)."""
        if math.isfinite(std_rad_s) and std_rad_s > 0.0:
            self._r = std_rad_s * std_rad_s

    def set_increment(self, increment_nm: float) -> None:
        """FRAME_MEAN: the known change u_k of the frame-mean clutch torque from the frame that
        ended at the last sample to the next one (ignored by the other models; a non-finite
        value counts as unknown, 0)."""
        self._increment_nm = increment_nm if math.isfinite(increment_nm) else 0.0

    def _initialise(self, engine_torque_nm: float, speed: float) -> None:
        p = self.params
        torque0 = (
            engine_torque_nm - p.damping_nm_s_rad * speed
            if self._init_torque_nm is None
            else self._init_torque_nm
        )
        x = [0.0] * self._n
        x[0], x[1] = speed, torque0
        diag = [p.speed_noise_std_rad_s**2, p.initial_torque_std_nm**2]
        if self._n == 3:
            rate_std = p.initial_rate_std_nm_s * (p.dt_s if self._frame_mean else 1.0)
            diag.append(rate_std**2)
        self._x = x
        self._p = [[d if i == j else 0.0 for j in range(self._n)] for i, d in enumerate(diag)]

    def _predict(self) -> tuple[list[float], list[list[float]]]:
        """The state and covariance (lists, by rows) at this sample from the last one and the
        held inputs: x = A x + B T_e (+ the increment), P = A P A^T + Q (+ the increment's
        error), in Python floats (`propagate_values`)."""
        assert self._x is not None
        te = self._engine_torque_nm
        q = self._q_rows
        if self._increment_gain_values is None:
            ax, p_cov = propagate_values(self._a_rows, self._x, self._p, q)
            return [axi + b * te for axi, b in zip(ax, self._b_values, strict=True)], p_cov
        # FRAME_MEAN (three states): Q with the increment's error, x with the increment
        inc = self._increment_nm
        extra = self.params.increment_error_fraction * abs(inc)
        if extra > 0.0:  # `_frame_mean_noise(params, extra, g)`, its constants kept
            e2 = extra * extra
            e00, e01, e02, e11, e12, e22 = self._noise_e_upper
            r00, r01, r02, r11, r12, r22 = self._noise_rate_upper
            (q00, q01, q02), (_, q11, q12), (_, _, q22) = q
            q01, q02, q12 = q01 + (e2 * e01 + r01), q02 + (e2 * e02 + r02), q12 + (e2 * e12 + r12)
            q = [
                [q00 + (e2 * e00 + r00), q01, q02],
                [q01, q11 + (e2 * e11 + r11), q12],
                [q02, q12, q22 + (e2 * e22 + r22)],
            ]
        (ax0, ax1, ax2), p_cov = propagate_values(self._a_rows, self._x, self._p, q)
        (b0, b1, b2), (g0, g1, g2) = self._b_values, self._increment_gain_values
        return [ax0 + b0 * te + g0 * inc, ax1 + b1 * te + g1 * inc, ax2 + b2 * te + g2 * inc], p_cov

    def predict(self, engine_torque_nm: float) -> ClutchTorqueEstimate:
        """A sample without a new speed measurement (a lost frame): predict to t_k with the
        inputs held since the last sample and fuse nothing (the covariance grows); T_e (the
        engine torque the TCU expects over [t_k, t_k+1]) is kept for the next prediction.
        Before the first sample there is nothing to predict from: `update` first."""
        if not math.isfinite(engine_torque_nm):
            raise ValueError(f"engine_torque_nm must be finite, got {engine_torque_nm!r}")
        if self._x is None:
            raise ValueError("predict before the first update: no state to predict from")
        xs, p_cov = self._predict()
        self._x, self._p = xs, p_cov
        self._engine_torque_nm = engine_torque_nm
        self._increment_nm = 0.0
        return ClutchTorqueEstimate(
            torque_nm=xs[1],
            speed_rad_s=xs[0],
            torque_std_nm=math.sqrt(max(p_cov[1][1], 0.0)),
        )

    def update(self, engine_torque_nm: float, engine_speed_rad_s: float) -> ClutchTorqueEstimate:
        """Predict to t_k with the inputs held since the last sample, fuse the speed sample
        w_e(t_k); T_e (over [t_k, t_k+1]) is kept for the next prediction."""
        if not math.isfinite(engine_torque_nm):
            raise ValueError(f"engine_torque_nm must be finite, got {engine_torque_nm!r}")
        if not math.isfinite(engine_speed_rad_s):
            raise ValueError(f"engine_speed_rad_s must be finite, got {engine_speed_rad_s!r}")
        if self._x is None:
            self._initialise(engine_torque_nm, engine_speed_rad_s)
            xs, rows = self._x, self._p
            assert xs is not None  # set by `_initialise`
        else:
            xs, p_cov = self._predict()
            # Scalar measurement of the first state: P - K H P, symmetrised.
            xs, rows = fuse_first_state_values(xs, p_cov, engine_speed_rad_s, self._r)
            self._x, self._p = xs, rows
        self._engine_torque_nm = engine_torque_nm
        self._increment_nm = 0.0
        return ClutchTorqueEstimate(
            torque_nm=xs[1],
            speed_rad_s=xs[0],
            torque_std_nm=math.sqrt(max(rows[1][1], 0.0)),
        )
