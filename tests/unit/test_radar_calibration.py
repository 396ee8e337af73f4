"""Calibration of the radar classifier's scores: the SNR-dependent temperature and the ECE."""

import numpy as np
import scipy.special

from services.radar.doppler_bands import velocity_band_shares
from services.radar_training.calibration import (
    expected_calibration_error,
    fit_snr_temperature,
    temperature,
)


def _draw(rng, n, a, b):
    """Labels drawn from softmax(z / T(snr)) with a known (a, b): a perfectly calibrated source."""
    snr = rng.uniform(0, 40, n)
    z = rng.normal(0, 3, (n, 3))
    p = scipy.special.softmax(z / temperature((a, b), snr)[:, None], axis=1)
    y = np.array([rng.choice(3, p=pi) for pi in p])
    return z, y, snr, p


def test_fit_recovers_a_temperature_that_falls_with_snr():
    rng = np.random.default_rng(0)
    z, y, snr, _ = _draw(rng, 6000, 1.0, -1.2)
    a, b = fit_snr_temperature(z, y, snr)
    assert abs(a - 1.0) < 0.15 and abs(b + 1.2) < 0.25


def test_ece_small_for_calibrated_scores_large_for_overconfident_ones():
    rng = np.random.default_rng(1)
    z, y, _snr, p = _draw(rng, 6000, 0.5, -0.5)
    assert expected_calibration_error(p, y) < 0.03
    over = scipy.special.softmax(3 * z, axis=1)
    assert expected_calibration_error(over, y) > 0.1
    assert expected_calibration_error(np.zeros((0, 3)), np.zeros(0)) is None


def test_velocity_band_shares_put_a_line_in_its_band_and_ignore_noise_bins():
    lam = 0.03
    f = np.fft.fftfreq(4096, 1 / 20000.0)
    P = np.zeros(f.size)
    P[np.argmin(np.abs(f - 2 * 5.0 / lam))] = 100.0  # a line at 5 m/s relative to the body
    P[np.abs(f) > 2 * 30 / lam] += 1.0  # residual noise, at the subtracted level, in the fast band
    s = velocity_band_shares(P, f, lam, noise_bin=1.0)
    assert np.isclose(sum(s), 1.0) and s[1] > 0.99
    assert velocity_band_shares(np.zeros(8), np.arange(8.0), lam, 1.0) == (0.0, 0.0, 0.0, 0.0)


def test_band_temperature_recovers_a_temperature_per_band():
    from services.radar_training.calibration import BAND_KNOTS_DB, band_log_temperature, fit_band_temperature

    rng = np.random.default_rng(3)
    true = np.array([1.2, 1.0, 0.7, 0.4, 0.2, 0.0, -0.1])  # log T per knot (falling with the SNR)
    snr = rng.uniform(0, 50, 8000)
    z = rng.normal(0, 3, (snr.size, 3))
    p = scipy.special.softmax(z / np.exp(band_log_temperature(true, snr))[:, None], axis=1)
    y = np.array([rng.choice(3, p=pi) for pi in p])
    v = fit_band_temperature(z, y, snr)
    assert len(v) == len(BAND_KNOTS_DB) and np.max(np.abs(v - true)) < 0.25 and np.all(np.diff(v) <= 1e-12)
    assert expected_calibration_error(scipy.special.softmax(z / np.exp(band_log_temperature(v, snr))[:, None],
                                                            axis=1), y) < 0.03
