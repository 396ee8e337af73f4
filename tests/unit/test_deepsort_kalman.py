"""Box Kalman filter: time in seconds, noise model, chi-square gate."""

import itertools

import numpy as np
import pytest
from scipy.stats import chi2

from services.camera.deepsort import CHI2INV95, KalmanFilter, KalmanParams


def test_chi2_table_matches_scipy():
    for dof, value in CHI2INV95.items():
        assert value == pytest.approx(chi2.ppf(0.95, dof), rel=1e-3)


def test_predict_zero_dt_is_identity_and_covariance_grows_with_dt():
    kf = KalmanFilter()
    mean, cov = kf.initiate([100.0, 50.0, 1.5, 20.0])
    m0, c0 = kf.predict(mean, cov, 0.0)
    np.testing.assert_allclose(m0, mean)
    np.testing.assert_allclose(c0, cov)
    traces = [np.trace(kf.predict(mean, cov, dt)[1][:4, :4]) for dt in (0.05, 0.1, 0.5, 1.0)]
    assert all(a < b for a, b in itertools.pairwise(traces))


def _run_constant_velocity(kf, seed=3):
    rng = np.random.default_rng(seed)
    v = np.array([80.0, -30.0])  # px/s
    t, p = 0.0, np.array([200.0, 300.0])
    mean, cov = kf.initiate([*p, 1.2, 25.0])
    for _ in range(60):
        dt = rng.uniform(0.05, 0.3)  # jittered and dropped frames
        t += dt
        p = p + v * dt
        mean, cov = kf.predict(mean, cov, dt)
        mean, cov = kf.update(mean, cov, np.r_[p + rng.normal(0, 1.0, 2), 1.2, 25.0])
    return mean, cov, p, v


def test_constant_velocity_estimated_with_irregular_dt():
    kf = KalmanFilter()
    mean, cov, p, v = _run_constant_velocity(kf)
    v_std = np.sqrt(np.diag(cov)[4:6])
    v0_std = np.sqrt(np.diag(kf.initiate([0, 0, 1.2, 25.0])[1])[4:6])
    # the default is agile (manoeuvring UAVs, 10 box heights per s^2), so it keeps a wide
    # velocity uncertainty; it must still shrink the prior and be consistent with it
    assert np.all(v_std < 0.25 * v0_std)
    assert np.all(np.abs(mean[4:6] - v) < 3 * v_std)
    np.testing.assert_allclose(mean[:2], p, atol=3.0)
    # a stiff filter (low acceleration noise) pins the same velocity down to a few px/s
    stiff = KalmanFilter(KalmanParams(acc_frac_ps2=0.5, acc_floor_pxps2=5.0))
    mean_s, cov_s, _, _ = _run_constant_velocity(stiff)
    np.testing.assert_allclose(mean_s[4:6], v, atol=4.0)
    assert np.all(np.sqrt(np.diag(cov_s)[4:6]) < v_std)


def test_update_shrinks_uncertainty():
    kf = KalmanFilter()
    mean, cov = kf.initiate([10.0, 10.0, 1.0, 12.0])
    mean, cov = kf.predict(mean, cov, 0.1)
    _, cov2 = kf.update(mean, cov, [11.0, 10.0, 1.0, 12.0])
    assert np.all(np.diag(cov2) <= np.diag(cov) + 1e-9)
    assert np.trace(cov2[:4, :4]) < np.trace(cov[:4, :4])


def test_gate_holds_95_percent_of_consistent_measurements():
    rng = np.random.default_rng(0)
    kf = KalmanFilter()
    mean, cov = kf.initiate([400.0, 200.0, 1.6, 18.0])
    for _ in range(5):
        mean, cov = kf.predict(mean, cov, 0.1)
        mean, cov = kf.update(mean, cov, mean[:4])
    mean, cov = kf.predict(mean, cov, 0.1)
    z_mean, S = kf.project(mean, cov)
    z = rng.multivariate_normal(z_mean, S, size=20000)
    d2 = kf.gating_distance(mean, cov, z)
    inside = np.mean(d2 <= CHI2INV95[4])
    assert 0.94 < inside < 0.96
    assert kf.gating_distance(mean, cov, z_mean[None])[0] == pytest.approx(0.0, abs=1e-9)
    far = z_mean + np.array([10 * np.sqrt(S[0, 0]), 0, 0, 0])
    assert kf.gating_distance(mean, cov, far[None])[0] > CHI2INV95[4]
