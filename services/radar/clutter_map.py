"""Stationary clutter versus a hovering target: the zero-Doppler echo per range bin.

The slow-time polynomial notch (:func:`services.radar.detection.suppress_clutter`) removes
whatever sits at zero Doppler: the ground and buildings, and also the body of a hovering
target. What tells them apart:

* over dwells, a rooftop radar's stationary clutter returns the same complex echo in every
  dwell, while a target that arrived (or a hovering one, whose phase wanders with
  millimetre drift) does not: :class:`ClutterMap` learns, per channel and range bin, the
  mean zero-Doppler echo (``static_mn``), how much it changes from dwell to dwell
  (``fluct_n``, wind-blown trees) and the moving (notch-residual) power the scene leaves in
  each bin (``resid_n``); bins holding a reported target are not learned, nor for
  :data:`HOLD_DWELLS` dwells after one was last reported there (``hold_n``): a hovering
  target missed in one dwell (its blades' flashes weak, a tree's sidelobes over it) would
  otherwise be learned as stationary clutter in that dwell and its body lost for good;
* within one dwell (no map yet), a body is a point in range, whereas ground clutter is
  spread over the range bins: the zero-Doppler power of a bin is compared with the median
  of its neighbours'.

A bin whose zero-Doppler power (less the learned clutter echo) exceeds its reference by
``BODY_RATIO`` holds a body there; the chain then keeps the zero-Doppler line for that
target (the learned clutter echo subtracted), so its body Doppler, SNR and micro-Doppler
features are those of the target and not of a notch. Pure numpy/scipy; the state is
explicit (functions take a map and return a new one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.ndimage

__all__ = ["BODY_RATIO", "CLUTTER_V_MAX_MPS", "HOLD_DWELLS", "MAP_ALPHA", "ClutterMap", "doppler_notch", "map_key",
           "static_component", "update_clutter_map", "zero_doppler_excess"]

CLUTTER_V_MAX_MPS = 1.0  # wind-blown vegetation sways slower than this (radial), m/s
BODY_RATIO = 20.0  # zero-Doppler excess over the clutter reference that marks a body (13 dB)
MAP_ALPHA = 0.2  # learning rate per dwell (a ~5-dwell memory)
NEIGHBOUR_BINS = 17  # within-dwell reference: median over this many bins around each bin
MIN_LEARNED = 2  # dwells a bin needs before its learned fluctuation is trusted
HOLD_DWELLS = 10  # dwells after a target was last reported in a bin before the bin is learned again (~7 s at 1.5 Hz)


@dataclass(frozen=True)
class ClutterMap:
    """Learned stationary echo of one radar's scene.

    Attributes
    ----------
    key : waveform signature the map belongs to (:func:`map_key`); another radar resets it.
    static_mn : (M, N) complex mean zero-Doppler echo per channel and range bin (FFT units).
    fluct_n : (N,) mean over channels of |static - learned| ^ 2: the echo's dwell-to-dwell change.
    resid_n : (N,) notch-residual power the scene leaves in each bin (integrated-profile units).
    count_n : (N,) dwells learned per bin.
    hold_n : (N,) dwells left before a bin where a target was reported may be learned again.
    """

    key: tuple
    static_mn: np.ndarray
    fluct_n: np.ndarray
    resid_n: np.ndarray
    count_n: np.ndarray
    hold_n: np.ndarray


def map_key(samples_shape: tuple[int, ...], wavelength_m: float, range_bin_m: float, range_offset_m: float,
            position_enu_m) -> tuple:
    """Signature of the radar and waveform a map is valid for."""
    return (tuple(int(v) for v in samples_shape[::2]), round(float(wavelength_m), 9), round(float(range_bin_m), 6),
            round(float(range_offset_m), 3), tuple(round(float(v), 2) for v in position_enu_m))


def static_component(spectra: np.ndarray) -> np.ndarray:
    """Zero-Doppler echo (slow-time mean) of range spectra (M, K, N) -> (M, N) complex."""
    return spectra.mean(axis=1)


def doppler_notch(x_kb: np.ndarray, prf_hz: float, band_hz: float) -> np.ndarray:
    """Remove the clutter band |f| < ``band_hz`` from slow-time signals (K, B): wind-blown trees.

    For a target whose body is outside the band (it moves), what lies inside is the swaying
    clutter of its range bins (up to tens of dB above a bird), never the target; the
    polynomial notch has already taken the static part and the dwell-edge steps.
    """
    K = x_kb.shape[0]
    X = scipy.fft.fft(x_kb, axis=0, workers=1)
    n = int(np.ceil(band_hz * K / prf_hz))  # bins 0..n-1 and K-n+1..K-1 lie inside the band
    if n <= 0:
        return x_kb
    X[:n] = 0
    X[K - n + 1:] = 0
    return scipy.fft.ifft(X, axis=0, workers=1)


def _neighbour_reference(power_n: np.ndarray) -> np.ndarray:
    return scipy.ndimage.median_filter(power_n, size=min(NEIGHBOUR_BINS, max(3, power_n.size | 1)), mode="nearest")


def zero_doppler_excess(static_mn: np.ndarray, cmap: ClutterMap | None, key: tuple, noise_level: float,
                        n_chirps: int) -> tuple[np.ndarray, np.ndarray]:
    """Zero-Doppler power per bin beyond the learned clutter, and the reference it is judged by.

    Returns
    -------
    excess_n : (N,) mean over channels of |static - learned clutter echo| ^ 2.
    ref_n : (N,) what clutter alone would leave there: the learned fluctuation where the bin
        has been learned, else the median of the neighbouring bins' zero-Doppler power;
        never below the noise of a slow-time mean (``noise_level / n_chirps``).
    """
    usable = cmap is not None and cmap.key == key and cmap.static_mn.shape == static_mn.shape
    d = static_mn - cmap.static_mn if usable else static_mn
    excess = (d.real**2 + d.imag**2).mean(axis=0)
    raw = (static_mn.real**2 + static_mn.imag**2).mean(axis=0)
    ref = _neighbour_reference(raw)
    if usable:
        ref = np.where(cmap.count_n >= MIN_LEARNED, np.maximum(cmap.fluct_n, 1e-3 * ref), ref)
    return excess, np.maximum(ref, 4.0 * noise_level / max(n_chirps, 1))


def update_clutter_map(cmap: ClutterMap | None, key: tuple, static_mn: np.ndarray, resid_n: np.ndarray,
                       target_bins: list[int], alpha: float = MAP_ALPHA) -> ClutterMap:
    """The map after one more dwell: learn every bin except those within 2 bins of a target
    reported in this dwell or in the :data:`HOLD_DWELLS` before it."""
    M, N = static_mn.shape
    if cmap is None or cmap.key != key or cmap.static_mn.shape != static_mn.shape:
        cmap = ClutterMap(key, np.zeros((M, N), np.complex64), np.zeros(N), np.zeros(N), np.zeros(N, np.int64),
                          np.zeros(N, np.int64))
    held = np.zeros(N, bool)
    for b in target_bins:
        held[max(0, b - 2): b + 3] = True
    hold = np.where(held, HOLD_DWELLS, np.maximum(cmap.hold_n - 1, 0))
    learn = ~held & (cmap.hold_n == 0)
    first = learn & (cmap.count_n == 0)
    d = static_mn - cmap.static_mn
    fl = (d.real**2 + d.imag**2).mean(axis=0)
    a = np.where(first, 1.0, np.where(learn, alpha, 0.0))
    static = cmap.static_mn + a[None, :] * d
    fluct = np.where(cmap.count_n >= 1, cmap.fluct_n + np.where(learn, alpha, 0.0) * (fl - cmap.fluct_n),
                     np.where(learn, 0.0, cmap.fluct_n))
    # a bin's first fluctuation sample is its second dwell's change
    fluct = np.where(learn & (cmap.count_n == 1), fl, fluct)
    resid = cmap.resid_n + a * (resid_n - cmap.resid_n)
    return ClutterMap(key, static.astype(np.complex64), fluct, resid, cmap.count_n + learn, hold)
