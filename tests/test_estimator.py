"""Clutch-torque estimators (16b): the plain backward difference and the Kalman filter.

The known signal is `hil.paper.identdata.make_estimator_data`: equation (4) integrated at 1 ms with a
launch-like clutch torque (0 -> 150 Nm ramp, 8 Nm 2 Hz judder, drop to 60 Nm), engine torque
held over each 10 ms frame, speed sensor noise 0.1 rad/s (a good crank sensor) and 0.5 rad/s
(a poor one; the rig's crank sensor, and the estimator's default, is 0.2 rad/s).

The RANDOM_RAMP model (the former default, with its former rate noise of 20 Nm/s) estimates the
torque at the sample, and is checked against it; the FRAME_MEAN model (the default) estimates
the mean over the frame that the sample closes, and is checked against that mean.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.tcu.clutch_map import ClutchMapParams, clutch_torque_nm
from firmware_sim.tcu.estimator import (
    ClutchTorqueKalman,
    EstimatorParams,
    TorqueModel,
    plain_clutch_torque_nm,
)
from firmware_sim.tcu.kisspoint import IdentStatus, trust_region_kisspoint
from hil.paper.identdata import make_estimator_data

SETTLE = 30  # samples (0.3 s) discarded while the filter forgets its prior
SEEDS = range(5)
#: speed noise [rad/s] -> stated bound on the Kalman error std on the known signal [Nm]
KALMAN_ERROR_BOUND_NM = {0.1: 1.3, 0.5: 3.5}
#: the former default estimator: random ramp, its rate noise 20 Nm/s
RAMP = {"model": TorqueModel.RANDOM_RAMP, "torque_rate_rw_std_nm_s": 20.0}
#: model -> (its parameters besides the speed noise, the truth it estimates)
MODELS = {
    TorqueModel.RANDOM_RAMP: (RAMP, "clutch_torque_nm"),
    TorqueModel.FRAME_MEAN: ({}, "clutch_torque_mean_nm"),
}


@pytest.fixture(scope="module")
def datasets():
    """The known signal for each seed and speed-noise level."""
    return {
        sigma: [
            make_estimator_data(np.random.default_rng(seed), speed_noise_std_rad_s=sigma)
            for seed in SEEDS
        ]
        for sigma in KALMAN_ERROR_BOUND_NM
    }


def _run_kalman(data, params):
    kf = ClutchTorqueKalman(params)
    out = [
        kf.update(te, w) for te, w in zip(data.engine_torque_nm, data.speed_meas_rad_s, strict=True)
    ]
    torque = np.array([e.torque_nm for e in out])
    std = np.array([e.torque_std_nm for e in out])
    speed = np.array([e.speed_rad_s for e in out])
    return torque, std, speed


def _plain(data, params):
    # Sample k uses the torque reported at k-1 (applied over [t_k-1, t_k]).
    return plain_clutch_torque_nm(
        data.engine_torque_nm[:-1], data.speed_meas_rad_s[1:], data.speed_meas_rad_s[:-1], params
    )


def test_plain_form_is_exact_on_noise_free_speed():
    p = EstimatorParams()
    data = make_estimator_data(np.random.default_rng(0), speed_noise_std_rad_s=0.0)
    plain = _plain(data, p)
    # Exact against the mean clutch torque over the differenced frame, up to the damping
    # term evaluated at t_k instead of over the frame (b_e * dw ~ 1e-2 Nm).
    err = plain - data.clutch_torque_mean_nm[1:]
    assert np.max(np.abs(err)) < 0.05, f"max error {np.max(np.abs(err)):.4f} Nm"


@pytest.mark.parametrize("model", list(MODELS))
@pytest.mark.parametrize("sigma", sorted(KALMAN_ERROR_BOUND_NM))
def test_kalman_recovers_known_torque_from_noisy_speed_and_beats_the_plain_form(
    datasets, sigma, model
):
    extra, truth = MODELS[model]
    p = EstimatorParams(speed_noise_std_rad_s=sigma, **extra)
    plain_std, kf_std, kf_bias, kf_reported = [], [], [], []
    for data in datasets[sigma]:
        plain_err = _plain(data, p) - data.clutch_torque_nm[1:]
        torque, std, _ = _run_kalman(data, p)
        err = (torque - getattr(data, truth))[SETTLE:]
        plain_std.append(np.std(plain_err[SETTLE:]))
        kf_std.append(np.std(err))
        kf_bias.append(np.mean(err))
        kf_reported.append(np.mean(std[SETTLE:]))
    plain_std_nm = float(np.mean(plain_std))
    kf_std_nm = float(np.mean(kf_std))
    theory = math.sqrt(2.0) * p.inertia_kg_m2 * sigma / p.dt_s
    report = (
        f"{model.value}, speed noise {sigma} rad/s: plain (16b) error std {plain_std_nm:.2f} Nm "
        f"(theory sqrt(2) J sigma / dt = {theory:.2f} Nm), Kalman error std {kf_std_nm:.2f} Nm, "
        f"bias {np.mean(kf_bias):+.2f} Nm, reported std {np.mean(kf_reported):.2f} Nm"
    )
    print(report)
    assert plain_std_nm == pytest.approx(theory, rel=0.15), report
    assert kf_std_nm < KALMAN_ERROR_BOUND_NM[sigma], report  # stated bound on this signal
    assert kf_std_nm < plain_std_nm / 2.5, report
    assert abs(np.mean(kf_bias)) < 0.3, report
    # The filter's own standard deviation is honest (within a factor 1.5).
    ratio = kf_std_nm / float(np.mean(kf_reported))
    assert 1 / 1.5 < ratio < 1.5, report


def test_random_walk_model_also_beats_the_plain_form_but_lags_the_ramp_model(datasets):
    sigma = 0.1
    p_rw = EstimatorParams(
        model=TorqueModel.RANDOM_WALK, torque_rw_std_nm=2.0, speed_noise_std_rad_s=sigma
    )
    p_ramp = EstimatorParams(speed_noise_std_rad_s=sigma, **RAMP)
    rms = {}
    for name, p in (("random_walk", p_rw), ("random_ramp", p_ramp)):
        errs = []
        for data in datasets[sigma]:
            torque, _, _ = _run_kalman(data, p)
            errs.append((torque - data.clutch_torque_nm)[SETTLE:])
        rms[name] = float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))
    data = datasets[sigma][0]
    plain_rms = float(np.sqrt(np.mean((_plain(data, p_ramp) - data.clutch_torque_nm[1:]) ** 2)))
    report = f"rms error: plain {plain_rms:.2f} Nm, " + ", ".join(
        f"{k} {v:.2f} Nm" for k, v in rms.items()
    )
    print(report)
    assert rms["random_walk"] < plain_rms, report
    assert rms["random_ramp"] < rms["random_walk"], report


def test_constant_torque_converges_without_bias():
    p = EstimatorParams()
    rng = np.random.default_rng(3)
    j, b, dt = p.inertia_kg_m2, p.damping_nm_s_rad, p.dt_s
    te, tfc, w = 80.0, 75.0, 120.0
    kf = ClutchTorqueKalman(p)
    kf.reset(torque_nm=0.0)
    est = []
    a = math.exp(-b * dt / j)
    for _ in range(400):
        est.append(kf.update(te, w + p.speed_noise_std_rad_s * rng.standard_normal()).torque_nm)
        w = a * w + (1 - a) / b * (te - tfc)  # exact step of (4)
    tail = np.array(est[200:])
    assert abs(tail.mean() - tfc) < 0.3, f"mean {tail.mean():.3f} Nm vs {tfc} Nm"


def test_reset_and_first_sample_initialisation():
    p = EstimatorParams()
    kf = ClutchTorqueKalman(p)
    assert not kf.initialised
    first = kf.update(50.0, 100.0)
    assert kf.initialised
    assert first.torque_nm == pytest.approx(50.0 - p.damping_nm_s_rad * 100.0)
    assert first.speed_rad_s == 100.0
    assert first.torque_std_nm == pytest.approx(p.initial_torque_std_nm)
    kf.update(50.0, 100.2)
    kf.reset(torque_nm=0.0)
    assert not kf.initialised
    assert kf.update(50.0, 100.0).torque_nm == 0.0


def test_bad_inputs_raise_value_errors():
    kf = ClutchTorqueKalman()
    with pytest.raises(ValueError, match="engine_speed_rad_s"):
        kf.update(10.0, math.nan)
    with pytest.raises(ValueError, match="engine_torque_nm"):
        kf.update(math.inf, 100.0)
    with pytest.raises(ValueError, match="speed_noise_std_rad_s"):
        EstimatorParams(speed_noise_std_rad_s=0.0)
    with pytest.raises(ValueError, match="inertia_kg_m2"):
        EstimatorParams(inertia_kg_m2=-0.2)
    with pytest.raises(ValueError, match="torque_nm"):
        kf.reset(torque_nm=math.nan)


def test_estimate_is_good_enough_for_kisspoint_identification():
    """End to end: noisy speed -> Kalman torque -> trust-region kiss-point (true 4.2 mm).

    Sensor noise: 0.5 rad/s on the engine speed (a poor sensor), 0.02 mm on the throwout
    position.

    A random-walk torque model lags the launch ramp (a bias of 1-2 Nm) and the lag shows up as
    a kiss-point error of a few hundredths of a mm; the ramp and frame-mean models have neither.
    """
    clutch = ClutchMapParams()
    kiss, t0, ramp = 4.2, 0.2, 1.5

    def progress(t):
        return np.clip((t - t0) / ramp, 0.0, 1.0)

    def position_mm(t):
        return 3.8 + 2.5 * (1.0 - (1.0 - progress(t)) ** 2)

    def slip_rad_s(t):
        return 5.0 + 145.0 * (1.0 - progress(t) ** 2)

    def torque_nm(t):
        return clutch_torque_nm(position_mm(t), kiss, slip_rad_s(t), clutch)

    errors = {"frame_mean": [], "random_ramp": [], "random_walk": [], "plain": []}
    for seed in range(3):
        rng = np.random.default_rng(seed)
        data = make_estimator_data(
            rng, duration_s=t0 + ramp, clutch_torque_fn=torque_nm, speed_noise_std_rad_s=0.5
        )
        slip = slip_rad_s(data.time_s)
        x = position_mm(data.time_s) + 0.02 * rng.standard_normal(data.time_s.size)
        use = data.time_s >= t0
        estimates = {
            "frame_mean": _run_kalman(data, EstimatorParams(speed_noise_std_rad_s=0.5))[0],
            "random_ramp": _run_kalman(data, EstimatorParams(speed_noise_std_rad_s=0.5, **RAMP))[0],
            "random_walk": _run_kalman(
                data, EstimatorParams(model=TorqueModel.RANDOM_WALK, torque_rw_std_nm=2.0)
            )[0],
            "plain": np.r_[np.nan, _plain(data, EstimatorParams())],
        }
        # The frame mean pairs with the position and slip over the same frame (as the TCU
        # feeds it to the identification: the mean of the sample and the one before).
        x_frame = np.r_[x[0], 0.5 * (x[1:] + x[:-1])]
        slip_frame = np.r_[slip[0], 0.5 * (slip[1:] + slip[:-1])]
        for name, torque in estimates.items():
            xs, ss = (x_frame, slip_frame) if name == "frame_mean" else (x, slip)
            res = trust_region_kisspoint(xs[use], ss[use], torque[use], 6.0)
            assert res.status is IdentStatus.CONVERGED, (name, res.message)
            errors[name].append(res.estimate_mm - kiss)
    report = ", ".join(f"{k}: max |error| {np.max(np.abs(v)):.4f} mm" for k, v in errors.items())
    print("kiss-point from estimated torque:", report)
    assert np.max(np.abs(errors["random_ramp"])) < 0.01, report
    assert np.max(np.abs(errors["frame_mean"])) < 0.01, report
    assert np.max(np.abs(errors["plain"])) < 0.05, report


def test_the_scalar_measurement_update_equals_its_numpy_form_bit_for_bit() -> None:
    from firmware_sim.tcu.kalman_update import fuse_first_state

    rng = np.random.default_rng(3)
    for n in (2, 3):
        for _ in range(500):
            m = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-3, 3)
            p = m @ m.T
            x = rng.normal(size=n) * 100.0
            z, r = float(rng.normal() * 100.0), float(rng.uniform(1e-4, 10.0))
            k = p[:, 0] / (p[0, 0] + r)
            x_ref = x + k * (z - x[0])
            q = p - np.outer(k, p[0])
            p_ref = 0.5 * (q + q.T)
            x_new, p_new = fuse_first_state(x, p, z, r)
            assert np.array_equal(x_new, x_ref) and np.array_equal(p_new, p_ref)


def test_a_lost_speed_sample_is_predicted_not_fused():
    """`predict` (a lost frame) advances the state on the model without a measurement: it
    equals the prediction `update` starts from, and the torque's uncertainty grows; the
    next `update` fuses again. Before any sample there is nothing to predict."""
    p = EstimatorParams()
    with pytest.raises(ValueError, match="before the first update"):
        ClutchTorqueKalman(p).predict(50.0)
    a, b = ClutchTorqueKalman(p), ClutchTorqueKalman(p)
    for w in (100.0, 100.4, 100.7):
        a.update(60.0, w)
        b.update(60.0, w)
    fused = a.update(60.0, 200.0)  # a wild sample moves the fused estimate
    predicted = b.predict(60.0)  # the held value is not a measurement: nothing moves it
    assert predicted.speed_rad_s != fused.speed_rad_s
    assert 100.7 < predicted.speed_rad_s < 102.0
    assert predicted.torque_std_nm > b.update(60.0, 101.2).torque_std_nm


def test_the_scalar_time_update_is_the_numpy_form_to_round_off() -> None:
    """`propagate_values` (A x, A P A^T + Q on an upper-triangular A, symmetric P and Q) agrees
    with the numpy products to a few ulps, and refuses an A that is not upper triangular."""
    from firmware_sim.tcu.kalman_update import propagate_values, upper_rows

    rng = np.random.default_rng(4)
    for n in (2, 3):
        for _ in range(300):
            a = np.triu(rng.normal(size=(n, n)))
            m, w = rng.normal(size=(n, n)), rng.normal(size=(n, n))
            p, q = m @ m.T, w @ w.T
            x = rng.normal(size=n) * 100.0
            ax, p_new = propagate_values(upper_rows(a), x.tolist(), p.tolist(), q.tolist())
            p_ref = a @ p @ a.T + q
            np.testing.assert_allclose(ax, a @ x, rtol=1e-13, atol=1e-12)
            np.testing.assert_allclose(p_new, p_ref, rtol=1e-12, atol=1e-12 * np.abs(p_ref).max())
            assert np.array_equal(np.array(p_new), np.array(p_new).T)
    with pytest.raises(ValueError, match="upper triangular"):
        upper_rows(np.array([[1.0, 0.0], [0.5, 1.0]]))
