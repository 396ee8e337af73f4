"""Clutter suppression and OS-CFAR detection on the non-coherently integrated range profile.

* :func:`suppress_clutter` removes the static (zero-Doppler) component of every range
  bin: a low-order polynomial over the dwell's slow time (ground, buildings; a hovering
  body too).
* :func:`integrate` averages ``|X|^2`` over receive channels and chirps: the
  non-coherently integrated profile, whose noise level is the per-chirp noise per bin.
* :func:`os_cfar` estimates the local noise with an ordered statistic (median) of the
  training cells on both sides (robust to a second target among them) and thresholds at
  the level that noise averaged over ``looks`` independent looks exceeds with
  probability ``pfa`` (a gamma law).
* :func:`detect_targets` keeps local maxima above both the CFAR threshold and
  ``min_snr_db``, drops the mainlobe and sidelobes of stronger peaks, and refines the
  range by parabolic interpolation.

SNR convention: ``(P - N) / N`` at the peak cell of the integrated, clutter-suppressed
profile: the mean per-chirp, per-channel SNR after the range FFT. Pure numpy/scipy.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.ndimage
import scipy.stats

__all__ = ["RangeDetection", "detect_targets", "integrate", "os_cfar", "suppress_clutter", "suppress_clutter_with_static"]

MAINLOBE_BINS = 2  # Hann mainlobe half-width
SIDELOBE_BINS = 8
SIDELOBE_DB = 28.0  # Hann peak sidelobe is -31 dB
CLUTTER_POLY_ORDER = 2


@dataclass(frozen=True)
class RangeDetection:
    """One CFAR detection: peak bin, refined range, SNR and the bins it occupies."""

    peak_bin: int
    range_m: float
    snr_db: float
    noise_level: float  # integrated-profile noise at the cell (power per bin per chirp)
    bins: tuple[int, ...]


@lru_cache(maxsize=16)
def _slow_time_basis(K: int, order: int) -> np.ndarray:
    """(K, order + 1) orthonormal polynomial basis over slow time (float32)."""
    t = np.linspace(-1.0, 1.0, K)
    q, _ = np.linalg.qr(np.vander(t, order + 1, increasing=True))
    return q.astype(np.float32)


def suppress_clutter(spectra: np.ndarray, order: int = CLUTTER_POLY_ORDER) -> np.ndarray:
    """Remove the static and slowly drifting part of every (channel, range bin).

    Subtracts the least-squares polynomial of degree ``order`` over slow time: a
    zero-Doppler notch about ``order / dwell`` wide that takes out ground and buildings,
    slowly swaying clutter, and the body of a hovering target. (M, K, N) -> (M, K, N).
    """
    return suppress_clutter_with_static(spectra, order)[0]


def suppress_clutter_with_static(spectra: np.ndarray, order: int = CLUTTER_POLY_ORDER
                                 ) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`suppress_clutter` of ``spectra``, its slow-time mean (M, N) complex64).

    The mean is the polynomial's constant term, read off the same projection (the basis'
    first column is the constant 1 / sqrt(K)), so the dwell is not passed over again.
    """
    K = spectra.shape[1]
    B = _slow_time_basis(K, order)
    Bt = np.ascontiguousarray(B.T)
    out = np.array(spectra, dtype=np.complex64, order="C")  # (M, K, N), a copy
    xv = out.view(np.float32)  # (M, K, 2 N) real view: real BLAS on I and Q at once, no transpose
    coef = np.matmul(Bt, xv)  # (M, order + 1, 2 N)
    xv -= np.matmul(B, coef)
    static = np.ascontiguousarray(coef[:, 0, :]).view(np.complex64) / np.float32(B[0, 0] * K)
    return out, static


def integrate(spectra: np.ndarray) -> np.ndarray:
    """Non-coherent integration over channels and chirps: (M, K, N) -> (N,) power."""
    M, K, N = spectra.shape
    if spectra.dtype == np.complex64 and spectra.flags.c_contiguous:
        v = spectra.view(np.float32)  # one pass, no |x|^2 temporary
        p = np.einsum("mkj,mkj->j", v, v).astype(np.float64).reshape(N, 2).sum(axis=1)
        return p / (M * K)
    p = spectra.real**2 + spectra.imag**2
    return p.mean(axis=(0, 1), dtype=np.float64)


def os_cfar(profile: np.ndarray, guard: int, train: int, pfa: float, looks: int) -> tuple[np.ndarray, np.ndarray]:
    """Ordered-statistic CFAR along range.

    Returns
    -------
    noise : (N,) local noise estimate (median of up to ``2 * train`` training cells).
    threshold : (N,) detection threshold, same units as ``profile``.
    """
    pad = guard + train
    padded = np.pad(profile, pad, mode="constant", constant_values=np.nan)
    win = np.lib.stride_tricks.sliding_window_view(padded, 2 * pad + 1)  # (n, 2 pad + 1)
    cells = np.concatenate([win[:, :train], win[:, train + 2 * guard + 1:]], axis=1)
    noise = _row_nanmedian(cells)
    noise = np.where(np.isfinite(noise), noise, np.median(profile))
    med_to_mean, factor = _gamma_factors(max(1, int(looks)), float(pfa))
    noise = noise * med_to_mean
    return noise, noise * factor


def _row_nanmedian(cells: np.ndarray) -> np.ndarray:
    """``np.nanmedian(cells, axis=1)`` for (n, m) rows (NaN for a row with no number), by one sort.

    NaN sorts last, so a row's numbers are its first ``count`` entries; this avoids the
    masked-array path ``nanmedian`` takes on small rows (3 ms for a 64-bin profile).
    """
    srt = np.sort(cells, axis=1)
    cnt = np.count_nonzero(~np.isnan(cells), axis=1)
    rows = np.arange(cells.shape[0])
    lo, hi = np.maximum((cnt - 1) // 2, 0), np.maximum(cnt // 2, 0)
    med = 0.5 * (srt[rows, lo] + srt[rows, np.minimum(hi, cells.shape[1] - 1)])
    return np.where(cnt > 0, med, np.nan)


@lru_cache(maxsize=64)
def _gamma_factors(looks: int, pfa: float) -> tuple[float, float]:
    """(mean / median, threshold / mean) of noise power averaged over ``looks`` looks."""
    med_to_mean = 1.0 / float(scipy.stats.gamma.median(looks, scale=1.0 / looks))
    return med_to_mean, float(scipy.stats.gamma.isf(pfa, looks, scale=1.0 / looks))


def detect_targets(profile: np.ndarray, range_axis_m: np.ndarray, *, guard: int, train: int, pfa: float,
                   looks: int, min_snr_db: float, max_targets: int,
                   known_noise: float | None = None) -> list[RangeDetection]:
    """CFAR detections on an integrated profile (N,), strongest first.

    ``known_noise`` is the calibrated thermal noise per bin (from the dwell's
    ``noise_power_w``), when the producer states it: SNRs are then measured against it
    (the OS estimate is biased upward next to a strong target's range sidelobes), and
    the threshold uses the larger of the two levels.
    """
    noise, thr = os_cfar(profile, guard, train, pfa, looks)
    if known_noise is not None and known_noise > 0:
        factor = _gamma_factors(max(1, int(looks)), float(pfa))[1]
        thr = np.maximum(thr, known_noise * factor)
        noise = np.full_like(noise, known_noise)
    n = profile.size
    snr = (profile - noise) / np.maximum(noise, 1e-300)
    is_max = profile == scipy.ndimage.maximum_filter1d(profile, size=2 * MAINLOBE_BINS + 1, mode="nearest")
    cand = np.flatnonzero(is_max & (profile > thr) & (snr > 10 ** (min_snr_db / 10)))
    cand = cand[np.argsort(-profile[cand])]
    kept: list[int] = []
    for c in cand:
        shadowed = any(abs(int(c) - k) <= SIDELOBE_BINS and profile[k] > profile[c] * 10 ** (SIDELOBE_DB / 10)
                       or abs(int(c) - k) <= MAINLOBE_BINS for k in kept)
        if not shadowed:
            kept.append(int(c))
        if len(kept) >= max_targets:
            break
    out = []
    bin_m = range_axis_m[1] - range_axis_m[0] if n > 1 else 1.0
    for k in kept:
        delta = 0.0
        if 0 < k < n - 1:
            a, b, c = np.log(np.maximum(profile[k - 1: k + 2], 1e-300))
            den = a - 2 * b + c
            delta = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0
        bins = tuple(range(max(0, k - 1), min(n, k + 2)))
        out.append(RangeDetection(k, float(range_axis_m[k] + delta * bin_m), float(10 * np.log10(snr[k])),
                                  float(noise[k]), bins))
    return out
