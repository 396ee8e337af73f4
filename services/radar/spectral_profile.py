"""Fixed-grid, radar-independent profiles of a target's Doppler spectrum and flash envelope.

The scalar micro-Doppler features (tip speed, flash rate, shares per speed band) each
summarise one property and fail together when one estimate goes wrong (a flash rate an
octave off, a tip edge lost in clutter). These profiles hand the classifier the shape
itself, sampled on grids of physical units, so one model reads every radar:

* velocity profile: over log-spaced bands of speed relative to the body, |v - v_body| in
  m/s (:data:`V_EDGES_MPS`), the share of Doppler bins standing :data:`NOISE_FACTOR`
  over their noise (occupancy: a rotor's flash band fills everything up to its tip speed,
  a bird's wings a few m/s) and the band's strongest bin against the dwell's strongest,
  dB / 25 in [-2, 0]; a band narrower than the radar's Doppler resolution takes the bin
  nearest its centre;
* envelope profile: the flash envelope's spectrum (mean removed, Hann window) on a
  log-spaced grid of rates in Hz (:data:`ENV_GRID_HZ`: each value the peak within
  +-4 % of the rate, over the peak of the whole grid; 0 above the envelope's Nyquist
  rate): one rotor's flash train is a line and its harmonics, four rotors at slightly
  different rates a cluster, wings nothing above a few tens of Hz.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ENV_GRID_HZ", "NOISE_FACTOR", "N_ENV", "N_VEL", "V_CENTRES_MPS", "V_EDGES_MPS", "envelope_profile",
           "velocity_profile"]

NOISE_FACTOR = 3.0  # as services.radar.doppler_bands: a bin 3x its noise level above it
V_EDGES_MPS = np.geomspace(0.15, 160.0, 13)  # 12 bands of |v - v_body|, m/s
V_CENTRES_MPS = np.sqrt(V_EDGES_MPS[:-1] * V_EDGES_MPS[1:])
N_VEL = V_EDGES_MPS.size - 1
ENV_GRID_HZ = np.geomspace(8.0, 900.0, 16)
N_ENV = ENV_GRID_HZ.size
ENV_HALF_WIDTH = 0.04
LEVEL_FLOOR_DB = -50.0


def velocity_profile(power: np.ndarray, f_rel_hz: np.ndarray, wavelength_m: float,
                     noise_bin: float) -> tuple[float, ...]:
    """(2 N_VEL,) occupancy then level per band of :data:`V_EDGES_MPS` (module docstring).

    Parameters
    ----------
    power : (K,) noise-subtracted dwell-long Doppler power spectrum (>= 0).
    f_rel_hz : (K,) Doppler of each bin relative to the body line, Hz (wrapped to +-PRF/2).
    wavelength_m : carrier wavelength, metres (v = f lambda / 2).
    noise_bin : mean noise power per bin that was subtracted from ``power``.
    """
    v = np.abs(f_rel_hz) * (wavelength_m / 2)
    order = np.argsort(v, kind="stable")  # equal speeds (the two sides) keep their order
    vs, ps = v[order], power[order]
    above = (ps > NOISE_FACTOR * noise_bin).astype(float)
    edges = np.searchsorted(vs, V_EDGES_MPS, side="left")  # band j: sorted bins edges[j]:edges[j + 1]
    occ = np.zeros(N_VEL)
    peak = np.zeros(N_VEL)
    for j in range(N_VEL):
        a, b = edges[j], edges[j + 1]
        if b > a:
            occ[j], peak[j] = above[a:b].sum() / (b - a), ps[a:b].max()
        elif vs.size:  # a band finer than the Doppler resolution: the bin nearest its centre
            c = V_CENTRES_MPS[j]
            i = min(a, vs.size - 1)
            if a > 0 and abs(vs[a - 1] - c) <= abs(vs[i] - c):
                i = int(np.searchsorted(vs, vs[a - 1], side="left"))  # first of equal speeds
            occ[j], peak[j] = above[i], ps[i]
    top = float(power.max()) if power.size else 0.0
    level = np.clip(10 * np.log10((peak + 1e-30) / (top + 1e-30)), LEVEL_FLOOR_DB, 0.0) / 25.0
    return tuple(float(x) for x in np.concatenate([occ, level]))


def envelope_profile(mag: np.ndarray | None, df_hz: float) -> tuple[float, ...]:
    """(N_ENV,) the envelope spectrum ``mag`` (bin spacing ``df_hz``) on :data:`ENV_GRID_HZ`; zeros for None."""
    if mag is None or mag.size < 2:
        return (0.0,) * N_ENV
    i0 = np.floor(ENV_GRID_HZ * (1 - ENV_HALF_WIDTH) / df_hz).astype(int)
    i1 = np.ceil(ENV_GRID_HZ * (1 + ENV_HALF_WIDTH) / df_hz).astype(int) + 1
    out = np.zeros(N_ENV)
    for j in range(N_ENV):
        if i0[j] < mag.size:
            out[j] = float(mag[i0[j]: min(i1[j], mag.size)].max())
    top = out.max()
    return tuple(float(x) for x in (out / top if top > 0 else out))
