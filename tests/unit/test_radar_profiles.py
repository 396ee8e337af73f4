"""Fixed-grid velocity and flash-envelope profiles of a target (services.radar.spectral_profile)."""

import numpy as np

from services.radar.spectral_profile import (
    ENV_GRID_HZ,
    N_ENV,
    N_VEL,
    V_CENTRES_MPS,
    envelope_profile,
    velocity_profile,
)


def _spectrum(lam, prf, K, v_tip, level):
    f = np.fft.fftfreq(K, 1.0 / prf)
    v = np.abs(f) * lam / 2
    p = np.where(v <= v_tip, level, 0.0)
    p[0] = 100 * level  # the body line
    return p, f


def test_a_flash_band_fills_the_bands_up_to_its_tip_speed_on_two_radars():
    for lam, prf, K in ((0.03, 25e3, 2048), (0.0125, 62.5e3, 8192)):
        p, f = _spectrum(lam, prf, K, 40.0, 10.0)
        prof = velocity_profile(p, f, lam, 1.0)
        occ, lvl = np.array(prof[:N_VEL]), np.array(prof[N_VEL:])
        inside = V_CENTRES_MPS < 30.0
        outside = V_CENTRES_MPS > 55.0
        assert np.all(occ[inside & (V_CENTRES_MPS > 1.0)] == 1.0) and np.all(occ[outside] == 0.0)
        assert np.allclose(lvl[inside & (V_CENTRES_MPS > 1.0)], -20 / 25) and np.all(lvl[outside] == -2.0)


def test_a_band_finer_than_the_doppler_resolution_takes_the_nearest_bin():
    lam, prf, K = 0.03, 2e3, 64  # 0.47 m/s bins: the lowest bands hold no bin of their own
    p, f = _spectrum(lam, prf, K, 5.0, 10.0)
    occ = np.array(velocity_profile(p, f, lam, 1.0)[:N_VEL])
    assert occ[V_CENTRES_MPS < 0.3].size and np.all(occ[V_CENTRES_MPS < 3.0] == 1.0)


def test_envelope_profile_peaks_at_the_flash_rate_and_is_zero_without_an_envelope():
    hop = 0.25e-3
    t = np.arange(320) * hop
    d = np.cos(2 * np.pi * 200.0 * t)
    n2 = 1 << 14
    mag = np.abs(np.fft.rfft(d * np.hanning(d.size), n=n2))
    prof = np.array(envelope_profile(mag, 1.0 / (n2 * hop)))
    assert prof.shape == (N_ENV,) and prof.max() == 1.0
    assert abs(ENV_GRID_HZ[int(np.argmax(prof))] - 200.0) / 200.0 < 0.2
    assert envelope_profile(None, 1.0) == (0.0,) * N_ENV
