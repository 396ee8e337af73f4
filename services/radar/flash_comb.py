"""Flash-rate helpers on a flash envelope and its spectrum: harmonic sums, octave checks, periodicity.

A rotor's blade flashes form a pulse train at the flash rate F; its envelope spectrum
holds lines at every multiple of F. These functions score candidate rates by
subharmonic summation (:func:`shs`), correct a rate one octave low from its empty odd
harmonics and measure its harmonic support (:func:`octave_check`), and give the envelope's
normalised autocorrelation at one period (:func:`autocorr_at`).
Inputs: ``mag`` the magnitude of a zero-padded envelope spectrum, bin spacing ``df`` Hz,
rates in Hz. Pure numpy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FLASH_MAX_HZ", "FLASH_MIN_HZ", "ODD_HARMONIC_MIN", "SHS_DECAY", "autocorr_at", "harmonic_levels",
           "octave_check", "shs"]

FLASH_MIN_HZ = 25.0
FLASH_MAX_HZ = 450.0
SHS_DECAY = 0.85  # harmonic weights of the subharmonic summation
ODD_HARMONIC_MIN = 0.35  # odd-harmonic level over even below which a rate is an octave low


def autocorr_at(d: np.ndarray, lag: float) -> float:
    """Normalised autocorrelation of a zero-mean series at a fractional lag, in [0, 1]."""
    ac0 = float(d @ d)
    if ac0 <= 0 or lag >= d.size - 2:
        return 0.0
    l0 = int(np.floor(lag))
    w1 = lag - l0
    a0 = float(d[:-l0] @ d[l0:]) if l0 > 0 else ac0
    a1 = float(d[:-(l0 + 1)] @ d[l0 + 1:])
    return float(np.clip(((1 - w1) * a0 + w1 * a1) / ac0 * d.size / (d.size - lag), 0.0, 1.0))


def shs(spec_mag: np.ndarray, df: float, F: np.ndarray, f_max: float, n_harm: int = 12) -> np.ndarray:
    """Subharmonic summation: sum_h SHS_DECAY^(h-1) |E(h F)| for each candidate rate F (G,).

    Decaying weights make the true rate beat both its subharmonics (odd harmonics
    missing) and its harmonics (fundamental missing).
    """
    h = np.arange(1, n_harm + 1)
    fh = F[:, None] * h[None, :]
    idx = np.rint(fh / df).astype(int)
    ok = (fh <= f_max) & (idx < spec_mag.size)
    vals = np.where(ok, spec_mag[np.minimum(idx, spec_mag.size - 1)], 0.0)
    return (vals * SHS_DECAY ** (h - 1)[None, :]).sum(axis=1)


def harmonic_levels(mag: np.ndarray, df: float, f: float, fmax: float, n: int = 8,
                     floor: float | None = None) -> np.ndarray:
    """Peak envelope-spectrum level (above its median, ``floor`` when known) within +-2 % of each
    harmonic h f, h = 1..n."""
    floor = float(np.median(mag)) if floor is None else floor
    out = np.zeros(n)
    fh = np.arange(1, n + 1) * f
    i0 = np.floor(0.98 * fh / df).astype(int)
    i1 = np.minimum(np.ceil(1.02 * fh / df).astype(int) + 1, mag.size)
    ok = (fh <= fmax) & (i0 < mag.size)
    m = int(np.argmin(ok)) if not ok.all() else n  # harmonics up to the first out of range
    if m:
        # one reduceat over the windows [i0, i1) (disjoint and ascending for +-2 % up to h = 24)
        idx = np.empty(2 * m, int)
        idx[0::2], idx[1::2] = i0[:m], i1[:m]
        peaks = np.maximum.reduceat(np.append(mag, -np.inf), idx)[0::2]
        out[:m] = np.maximum(peaks - floor, 0.0)
    return out


def octave_check(mag: np.ndarray, df: float, fr: float, fmax: float,
                  floor: float | None = None) -> tuple[float, float]:
    """Correct a rate one octave low, and measure how well its harmonics support it.

    A train of flashes at F has lines at every multiple of F; read at F / 2, its odd
    harmonics (F / 2, 3 F / 2, ...) are empty. So while the odd harmonics of the rate hold
    less than ``ODD_HARMONIC_MIN`` of the even ones' level, the rate is doubled (within the
    flash band). Support: the share of the first harmonics' level on the rate's own lines
    rather than halfway between them (1: clean; near 0.5: as likely the octave below).
    ``floor``: the median of ``mag`` when already known.
    """
    floor = float(np.median(mag)) if floor is None else floor
    for _ in range(2):
        lv = harmonic_levels(mag, df, fr, fmax, 8, floor)
        odd, even = lv[0::2].sum(), lv[1::2].sum()
        if 2 * fr <= FLASH_MAX_HZ and even > 0 and odd < ODD_HARMONIC_MIN * even:
            fr *= 2.0
        else:
            break
    on = harmonic_levels(mag, df, fr, fmax, 4, floor).sum()
    half = harmonic_levels(mag, df, fr / 2, fmax, 8, floor)[0::2].sum()  # the lines between
    return fr, float(on / max(on + half, 1e-30))
