"""Where a target's moving power sits in radial velocity: shares of its Doppler spectrum per speed band.

A rotor's blades spread the echo up to the tip speed (tens of m/s, quadrotors 30-80 m/s,
helicopters' main rotors 60-150 m/s), a bird's wings only to a few m/s around the body,
a swaying tree to tenths of a m/s. The share of the non-body Doppler power in each band
of speed relative to the body (:data:`V_BANDS_MPS`) is a radar-independent description of
that spread (physical speeds, not Doppler bins), read off the dwell-long spectrum the body
Doppler is measured on. Pure numpy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["NOISE_FACTOR", "V_BANDS_MPS", "velocity_band_shares"]

NOISE_FACTOR = 3.0  # a bin 3x its noise level above it (6 dB over noise in all): P(noise) ~ e^-4
V_BANDS_MPS = ((0.3, 2.0), (2.0, 8.0), (8.0, 25.0), (25.0, np.inf))  # |v - v_body|, m/s


def velocity_band_shares(power: np.ndarray, f_rel_hz: np.ndarray, wavelength_m: float,
                         noise_bin: float) -> tuple[float, ...]:
    """Share of the power outside the body line (|v_rel| >= 0.3 m/s) in each band of :data:`V_BANDS_MPS`.

    Only bins standing :data:`NOISE_FACTOR` times their noise level above it count: the
    residual noise of a wide band (many bins) would otherwise outweigh a narrow line.

    Parameters
    ----------
    power : (K,) noise-subtracted Doppler power spectrum (>= 0).
    f_rel_hz : (K,) Doppler of each bin relative to the body line, Hz (wrapped to +-PRF/2).
    wavelength_m : carrier wavelength, metres (v = f lambda / 2).
    noise_bin : mean noise power per bin that was subtracted from ``power``.

    Returns
    -------
    One share per band, each in [0, 1], summing to 1 (all zeros when nothing moves).
    """
    v = np.abs(f_rel_hz) * wavelength_m / 2
    power = np.where(power > NOISE_FACTOR * noise_bin, power, 0.0)
    total = float(power[v >= V_BANDS_MPS[0][0]].sum())
    if total <= 0:
        return tuple(0.0 for _ in V_BANDS_MPS)
    return tuple(float(power[(v >= lo) & (v < hi)].sum() / total) for lo, hi in V_BANDS_MPS)
