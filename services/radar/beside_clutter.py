"""Targets beside swaying clutter: the range profile around a tree without the tree's sway.

A wind-blown tree leaves its sway (|v| < :data:`services.radar.clutter_map.CLUTTER_V_MAX_MPS`)
in the clutter-suppressed profile, tens of dB above a small drone: the CFAR's local-maximum
test and its mainlobe exclusion (:func:`services.radar.detection.detect_targets`) then hide
a target one to three bins away even after the chain has dropped the tree as clutter. A
hovering rotorcraft's echo there is its blades' micro-Doppler, spread far beyond the sway
band; so around every detection dropped as swaying clutter the chain measures the profile
again without that band (:func:`profile_without_sway`) and looks for targets on it.

Units: profile power per bin per chirp (as :func:`services.radar.detection.integrate`).
Pure numpy/scipy, no I/O.
"""

from __future__ import annotations

import numpy as np

from services.radar.clutter_map import doppler_notch
from services.radar.detection import SIDELOBE_BINS

__all__ = ["profile_without_sway", "sway_neighbourhood"]


def sway_neighbourhood(clutter_bins: list[int], n_bins: int, reach: int = SIDELOBE_BINS) -> np.ndarray:
    """Sorted bins within ``reach`` of any of ``clutter_bins`` (the bins a tree's sidelobes reach)."""
    near = np.zeros(n_bins, bool)
    for b in clutter_bins:
        near[max(0, b - reach): b + reach + 1] = True
    return np.flatnonzero(near)


def profile_without_sway(spectra: np.ndarray, profile: np.ndarray, bins: np.ndarray, prf_hz: float,
                         band_hz: float) -> np.ndarray:
    """``profile`` (N,) with ``bins`` replaced by their power outside the sway band.

    ``spectra`` (M, K, N): the range spectra before the polynomial clutter notch (its fit of
    a tree's slow sway is a ramp over the dwell, whose spectrum leaks over every Doppler:
    20 dB of a tree's power stayed outside the band); the other bins keep their power.
    """
    out = np.array(profile, dtype=np.float64)
    if bins.size == 0:
        return out
    M, K, _ = spectra.shape
    x = spectra[:, :, bins].transpose(1, 0, 2).reshape(K, M * bins.size)  # (K, M B)
    y = doppler_notch(x, prf_hz, band_hz)
    p = (y.real**2 + y.imag**2).reshape(K, M, bins.size).mean(axis=(0, 1))
    out[bins] = p
    return out
