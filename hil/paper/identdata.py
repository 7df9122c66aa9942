"""Seeded synthetic data for the estimator and the kiss-point identification.

Used by the tests, the benchmark and the reproduction of the paper's Figs. 1-3 (rig code, not
firmware: nothing in firmware_sim uses it). Everything is driven by a caller-supplied
`numpy.random.Generator`, so a seed fixes the data.

`make_engagement_data` produces one slip phase of a launch: the throwout position moves along
a launch ramp from just below the kiss-point towards ~6-6.5 mm, the slip speed falls from
~150 rad/s towards lock-up, and the "estimated" clutch torque is the model (16a) plus zero-mean
white noise of the given variance, as in the paper's simulations. The paper's Fig. 2 noise on
x_cls is represented by drawing, per sample, x_cls + e (e ~ N(0, var)) in the data-generating
model; the identification keeps using the nominal x_cls.

`make_estimator_data` simulates the engine-side equation (4), J_ef dw_e/dt = T_e - b_e w_e -
T_fc, with a known smooth clutch-torque profile (1 ms integration steps), an engine torque held
over each 10 ms frame (the ECU reports at t_k the torque it applies over [t_k, t_k+1]) and a
noisy speed sensor sampled every frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from firmware_sim._checks import require_count, require_non_negative, require_positive
from firmware_sim.tcu.clutch_map import ClutchMapParams, clutch_torque_nm

__all__ = [
    "PAPER_NOISE_SETTINGS",
    "NoiseSetting",
    "EngagementData",
    "make_engagement_data",
    "EstimatorData",
    "make_estimator_data",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class NoiseSetting:
    """A noise setting of the paper's identification figures.

    torque_noise_var_nm2: variance of the white noise on the torque estimate [N^2 m^2].
    xcls_noise_var_mm2: variance of the white noise on x_cls [mm^2].
    """

    name: str
    torque_noise_var_nm2: float
    xcls_noise_var_mm2: float


#: Fig. 1 (torque noise only), Fig. 2 (x_cls noise only), Fig. 3 (both, smaller).
PAPER_NOISE_SETTINGS: tuple[NoiseSetting, ...] = (
    NoiseSetting("fig1_torque", 4.0943, 0.0),
    NoiseSetting("fig2_xcls", 0.0, 0.002),
    NoiseSetting("fig3_both", 2.031, 0.001),
)


@dataclass(frozen=True)
class EngagementData:
    """One synthetic slip phase (arrays of equal length, one entry per 10 ms sample).

    x_mm: throwout-bearing position [mm]; slip_rad_s: slip speed w_fc [rad/s];
    torque_true_nm: noise-free clutch torque of the data-generating model [Nm];
    torque_hat_nm: the noisy torque estimate the identification sees [Nm];
    x_cls_mm: the per-sample x_cls used to generate the data [mm];
    kisspoint_mm: the true kiss-point [mm].
    """

    x_mm: FloatArray
    slip_rad_s: FloatArray
    torque_true_nm: FloatArray
    torque_hat_nm: FloatArray
    x_cls_mm: FloatArray
    kisspoint_mm: float


def make_engagement_data(
    rng: np.random.Generator,
    kisspoint_mm: float,
    n_samples: int,
    torque_noise_var_nm2: float,
    xcls_noise_var_mm2: float,
    clutch: ClutchMapParams | None = None,
    x_start_mm: float | None = None,
    x_end_mm: float = 6.3,
    slip_start_rad_s: float = 150.0,
    slip_end_rad_s: float = 5.0,
    position_noise_std_mm: float = 0.0,
) -> EngagementData:
    """Synthetic slip-phase samples of a launch, as described in the module docstring.

    The position follows an ease-out ramp x(s) = x_start + (x_end - x_start)(1 - (1 - s)^2),
    s in [0, 1] (fast approach, slow end as torque builds up); x_start defaults to 0.4 mm below
    the kiss-point. The slip speed falls as slip_end + (slip_start - slip_end)(1 - s^2).
    position_noise_std_mm adds sensor noise to the reported position (the data-generating
    model sees the true position).
    """
    clutch = ClutchMapParams() if clutch is None else clutch
    require_count("n_samples", n_samples, 2)
    require_non_negative("torque_noise_var_nm2", torque_noise_var_nm2)
    require_non_negative("xcls_noise_var_mm2", xcls_noise_var_mm2)
    require_non_negative("position_noise_std_mm", position_noise_std_mm)
    if not (0.0 <= kisspoint_mm < clutch.x_cls_mm):
        raise ValueError(
            f"kisspoint_mm must lie in [0, x_cls_mm = {clutch.x_cls_mm}), got {kisspoint_mm!r}"
        )
    x_start = kisspoint_mm - 0.4 if x_start_mm is None else x_start_mm
    if not (0.0 <= x_start < x_end_mm <= clutch.stroke_max_mm):
        raise ValueError(
            f"need 0 <= x_start_mm < x_end_mm <= stroke_max_mm, got x_start_mm={x_start!r}, "
            f"x_end_mm={x_end_mm!r}"
        )
    s = np.linspace(0.0, 1.0, n_samples)
    x_true = x_start + (x_end_mm - x_start) * (1.0 - (1.0 - s) ** 2)
    slip = slip_end_rad_s + (slip_start_rad_s - slip_end_rad_s) * (1.0 - s**2)
    x_cls = clutch.x_cls_mm + math.sqrt(xcls_noise_var_mm2) * rng.standard_normal(n_samples)
    # A draw of x_cls at or below the kiss-point would make (2) undefined; it is ~60 sigma
    # away for the paper's settings, so clipping never changes their data.
    x_cls = np.maximum(x_cls, kisspoint_mm + 1e-3)
    torque_true = clutch_torque_nm(x_true, kisspoint_mm, slip, clutch, x_cls_mm=x_cls)
    torque_hat = torque_true + math.sqrt(torque_noise_var_nm2) * rng.standard_normal(n_samples)
    x_meas = x_true + position_noise_std_mm * rng.standard_normal(n_samples)
    return EngagementData(
        x_mm=x_meas,
        slip_rad_s=slip,
        torque_true_nm=torque_true,
        torque_hat_nm=torque_hat,
        x_cls_mm=x_cls,
        kisspoint_mm=float(kisspoint_mm),
    )


@dataclass(frozen=True)
class EstimatorData:
    """Samples of a simulated engine for the clutch-torque estimator (one per frame).

    time_s: sample instants t_k [s]; engine_torque_nm: T_e reported at t_k and applied over
    [t_k, t_k+1] [Nm]; speed_true_rad_s / speed_meas_rad_s: engine speed at t_k, exact and
    with sensor noise [rad/s]; clutch_torque_nm: the true clutch torque at t_k [Nm];
    clutch_torque_mean_nm: its mean over [t_k-1, t_k] (what a backward difference sees) [Nm].
    """

    time_s: FloatArray
    engine_torque_nm: FloatArray
    speed_true_rad_s: FloatArray
    speed_meas_rad_s: FloatArray
    clutch_torque_nm: FloatArray
    clutch_torque_mean_nm: FloatArray


def _launch_clutch_torque_nm(t: FloatArray) -> FloatArray:
    """A launch-like clutch torque: 0 for 0.3 s, a smooth rise to 150 Nm over 1 s, a hold
    with a 2 Hz, 8 Nm ripple (judder), then a smooth drop to 60 Nm."""
    rise = np.clip((t - 0.3) / 1.0, 0.0, 1.0)
    base = 150.0 * (3 * rise**2 - 2 * rise**3)
    drop = np.clip((t - 2.3) / 0.5, 0.0, 1.0)
    base = base - 90.0 * (3 * drop**2 - 2 * drop**3)
    ripple = np.where(t > 1.3, 8.0 * np.sin(2 * np.pi * 2.0 * (t - 1.3)), 0.0)
    return base + ripple


def make_estimator_data(
    rng: np.random.Generator,
    duration_s: float = 3.0,
    dt_s: float = 0.01,
    inertia_kg_m2: float = 0.20,
    damping_nm_s_rad: float = 0.03,
    speed_noise_std_rad_s: float = 0.1,
    initial_speed_rad_s: float = 150.0,
    substeps: int = 10,
    clutch_torque_fn: Callable[[FloatArray], FloatArray] | None = None,
) -> EstimatorData:
    """Simulate (4) with a known clutch torque T_fc(t) (vectorised function of time [s]).

    clutch_torque_fn defaults to the launch-like profile of `_launch_clutch_torque_nm`.

    The engine torque follows the clutch torque one frame late plus 10 Nm and a slow 0.7 Hz,
    15 Nm swing (an engine controller that roughly holds the speed), held over each frame. The
    speed is integrated exactly over `substeps` sub-steps per frame with the clutch torque held
    at its sub-step midpoint value.
    """
    require_non_negative("speed_noise_std_rad_s", speed_noise_std_rad_s)
    require_positive("duration_s", duration_s)
    require_positive("dt_s", dt_s)
    require_positive("inertia_kg_m2", inertia_kg_m2)
    require_count("substeps", substeps, 1)
    tfc_fn = _launch_clutch_torque_nm if clutch_torque_fn is None else clutch_torque_fn
    n = int(round(duration_s / dt_s)) + 1
    t = np.arange(n, dtype=np.float64) * dt_s
    h = dt_s / substeps
    a = math.exp(-damping_nm_s_rad * h / inertia_kg_m2)
    gain = h / inertia_kg_m2 if damping_nm_s_rad == 0.0 else (1.0 - a) / damping_nm_s_rad
    w = np.empty(n)
    te = np.empty(n)
    tfc_mean = np.empty(n)
    w[0] = initial_speed_rad_s
    tfc_mean[0] = tfc_fn(t[:1])[0]
    for k in range(n):
        prev_tfc = tfc_fn(np.array([t[k] - dt_s]))[0]
        te[k] = prev_tfc + 10.0 + 15.0 * math.sin(2 * math.pi * 0.7 * t[k])
        if k + 1 < n:
            mids = t[k] + (np.arange(substeps) + 0.5) * h
            tfc_sub = tfc_fn(mids)
            wk = w[k]
            for tfc in tfc_sub:
                wk = a * wk + gain * (te[k] - tfc)
            w[k + 1] = wk
            tfc_mean[k + 1] = float(np.mean(tfc_sub))
    w_meas = w + speed_noise_std_rad_s * rng.standard_normal(n)
    return EstimatorData(
        time_s=t,
        engine_torque_nm=te,
        speed_true_rad_s=w,
        speed_meas_rad_s=w_meas,
        clutch_torque_nm=tfc_fn(t),
        clutch_torque_mean_nm=tfc_mean,
    )
