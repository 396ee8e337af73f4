"""Micro-Doppler features of one target: body Doppler, blade-tip speed, flash rate, blade count.

From the target's beamformed slow-time signal (K, B) and its Gabor spectrogram:

* body Doppler: peak of the dwell-long Doppler spectrum -> radial velocity
  ``v_r = -f_D lambda / 2`` (positive receding);
* tip Doppler: per side of the body line, the outermost Doppler where the time-maximum of
  the spectrogram (the blade flashes, flat from the hub to the tip Doppler in Chen's
  model) still reaches half its in-band level; tip speed ``f_tip lambda / (2 cos el)``
  for a horizontal rotor seen at elevation el;
* flash envelope: spectrogram energy per frame in the blade band; its real cepstrum gives
  the flash period (coarse), a harmonic comb on its spectrum refines the flash rate;
* periodicity: the envelope's normalised autocorrelation at one flash period;
* parity: correlation of the approaching-side and receding-side envelopes (even blade
  counts flash on both sides at once, odd counts alternate, giving 2 N Omega flashes);
* blade/body power ratio, Doppler spread (second moment) in m/s, and the moving power's
  shares per band of speed relative to the body (:mod:`services.radar.doppler_bands`);
* fixed-grid profiles of the Doppler spectrum (occupancy and level per band of speed
  relative to the body) and of the flash envelope's spectrum (on a grid of rates), for the
  classifier (:mod:`services.radar.spectral_profile`);
* flash confidence: the envelope's periodicity at the rate and the share of its harmonic
  level on the rate's own lines (an octave-low rate, whose odd harmonics are empty, is
  doubled first); below :data:`FLASH_MIN_CONFIDENCE` the rate is not published; beside it
  the harmonic support alone. (A subharmonic summation over the whole 25-450 Hz band with
  no cepstral first guess was tried: within 3 % for 0.895 of the calibration split's
  rotorcraft at >= 15 dB against 0.898 for this estimate, so it is not used);
* wingbeat: not estimated (None). One 20-90 ms dwell holds under one beat of a 2-12 Hz
  wingbeat; on dwells long enough (0.42 s, 9.5 GHz) the wing-band envelope repeats at twice
  the wingbeat, and its harmonics (2, 4, 6 times) and the up/down-stroke symmetry leave the
  fundamental ambiguous: a comb over that envelope found 5 of 13 simulated birds, the
  earlier strongest-line estimate 0 of 6, so nothing is published rather than a wrong rate.

Pure numpy/scipy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.fft
import scipy.stats

from services.radar.doppler_bands import velocity_band_shares
from services.radar.flash_comb import (
    FLASH_MAX_HZ,
    FLASH_MIN_HZ,
    autocorr_at,
    octave_check,
    shs,
)
from services.radar.gabor import Spectrogram
from services.radar.spectral_profile import N_ENV, N_VEL, envelope_profile, velocity_profile

__all__ = ["FLASH_MAX_HZ", "FLASH_MIN_CONFIDENCE", "FLASH_MIN_HZ", "MicroFeatures", "blade_count_and_rate", "body_doppler_hz",
           "body_spectrum", "hann_window", "microdoppler_features"]

BODY_HALF_WIDTH_HZ = 600.0  # spectrogram body line (window resolution) excluded from the blade band
GAP_BINS = 2
MIN_BAND_BINS = 2  # a flash band holds at least two above-noise cells clear of the body's leakage
ODD_SIDE_PERIODICITY = 0.5  # per-side periodicity below half the combined one: odd blade count
LEAK_MARGIN = 10.0  # flash band must exceed the body line's window leakage by 10 dB
FAST_BODY_RATIO = 8.0  # power near the faster symmetry centre over the slower one's to pick it
PERIODICITY_FULL = 0.5  # envelope periodicity that counts as a fully periodic flash train
FLASH_MIN_CONFIDENCE = 0.3  # below it the flash rate (and rotation rate) is published as null


@dataclass(frozen=True)
class MicroFeatures:
    body_doppler_hz: float
    radial_velocity_mps: float
    tip_doppler_hz: float  # 0 when no micro-Doppler reaches above the noise
    tip_speed_mps: float | None
    flash_rate_hz: float | None
    periodicity: float
    parity: float  # +1 flashes on both sides together (even N), -1 alternating (odd N)
    cepstral_prominence: float
    blade_power_ratio_db: float
    v_spread_mps: float
    side_periodicity: float  # per-side envelope autocorrelation at one flash period
    envelope_t_s: np.ndarray
    envelope: np.ndarray
    cepstrum_q_s: np.ndarray
    cepstrum: np.ndarray
    flash_confidence: float = 0.0  # [0, 1]: envelope periodicity at the rate and its harmonic support
    wingbeat_hz: float | None = None  # a bird's wingbeat: not estimated (module docstring), always None
    v_band_shares: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # moving power per speed band (doppler_bands)
    v_profile: tuple[float, ...] = (0.0,) * (2 * N_VEL)  # occupancy, level per speed band (spectral_profile)
    env_profile: tuple[float, ...] = (0.0,) * N_ENV  # flash-envelope spectrum on a grid of rates (spectral_profile)
    flash_support: float = 0.0  # share of the first harmonics' level on the rate's own lines (_octave_check)

    @property
    def published_flash_rate_hz(self) -> float | None:
        """The flash rate when its confidence reaches :data:`FLASH_MIN_CONFIDENCE`, else None."""
        return self.flash_rate_hz if self.flash_confidence >= FLASH_MIN_CONFIDENCE else None


@lru_cache(maxsize=64)
def _cell_threshold(cells: int, looks: int) -> float:
    """Level that noise (mean 1, ``looks`` looks) exceeds in 0.1 of ``cells`` cells."""
    return float(scipy.stats.gamma.isf(0.1 / cells, looks, scale=1.0 / looks))


def _wrap(f, prf):
    return (f + prf / 2) % prf - prf / 2


@lru_cache(maxsize=32)
def hann_window(n: int, dtype: str = "float64") -> np.ndarray:
    """np.hanning(n) (cached, read-only)."""
    w = np.hanning(n).astype(dtype)
    w.flags.writeable = False
    return w


def body_spectrum(x_kb: np.ndarray, prf_hz: float, noise_per_sample: float) -> tuple[np.ndarray, np.ndarray]:
    """(P (K,), f (K,)): the noise-subtracted dwell-long Doppler power of slow time (K, B), Hann window."""
    K = x_kb.shape[0]
    w = hann_window(K, "float32")
    X = scipy.fft.fft(x_kb * w[:, None], axis=0)
    P = (X.real**2 + X.imag**2).sum(axis=1) - noise_per_sample * float(np.sum(w**2)) * x_kb.shape[1]
    f = scipy.fft.fftfreq(K, 1.0 / prf_hz)
    return np.maximum(P, 0.0), f


def _body_doppler(P: np.ndarray, prf_hz: float) -> float:
    """Body Doppler: the centre of symmetry of the Doppler spectrum P (K,), Hz.

    A rotor's micro-Doppler is symmetric about the body line, and the body line itself is
    its own centre, so the peak of the circular autoconvolution of P sits at twice the
    body Doppler; this also works when the clutter notch has removed a hovering body.
    The two solutions half a PRF apart are told apart by the power near each.
    """
    K = P.size
    A = np.fft.fft(P)
    conv = np.fft.ifft(A * A).real  # conv[n] = sum_m P[m] P[n - m]
    n = int(np.argmax(conv))
    df = prf_hz / K
    k1 = (n / 2.0) % K
    k2 = (k1 + K / 2.0) % K
    w = max(2, K // 256)

    def near(k):
        idx = (np.arange(-w, w + 1) + round(k)) % K
        return P[idx].sum()

    # the two are told apart by the power near each, but only a clear body line picks the
    # faster one: a hovering body removed by the notch (or buried in ground clutter) leaves
    # blade flashes, which reach the band edge, near both; then the slower one wins (no
    # rotorcraft or bird flies at half the unambiguous speed, >= 75 m/s on an accepted dwell)
    p1, p2 = near(k1), near(k2)
    slow, fast = (k1, k2) if min(k1, K - k1) <= min(k2, K - k2) else (k2, k1)
    p_slow, p_fast = (p1, p2) if slow == k1 else (p2, p1)
    k = fast if p_fast > FAST_BODY_RATIO * p_slow else slow
    # refine on a local maximum of the line, if there is one close by
    idx = (np.arange(-3, 4) + round(k)) % K
    j = idx[int(np.argmax(P[idx]))]
    if P[j] > 4 * np.median(P) and 0 < j < K - 1:
        a, b, c = np.log(P[[j - 1, j, j + 1]] + 1e-30)
        den = a - 2 * b + c
        k = j + (float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0)
    f = k * df
    return float(f - prf_hz if f >= prf_hz / 2 else f)


def body_doppler_hz(x_kb: np.ndarray, prf_hz: float, noise_per_sample: float,
                    spectrum: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """Body Doppler of a target's beamformed slow time (K, B), Hz (centre of symmetry); ``spectrum``:
    its :func:`body_spectrum` when already computed."""
    P, _ = body_spectrum(x_kb, prf_hz, noise_per_sample) if spectrum is None else spectrum
    return _body_doppler(P, prf_hz)


def _tip_edge(tmax: np.ndarray, frel: np.ndarray, side: float, thr_f: np.ndarray,
              masked: np.ndarray) -> float:
    """Outer edge of the flash band on one side of the body line, Hz (0 when none).

    The flash band is contiguous from the hub (body Doppler) to the tip Doppler, so the
    band is the run of above-noise bins that starts next to the body line (gaps of up
    to ``GAP_BINS`` allowed, the bins swamped by the body line's window leakage,
    ``masked``, skipped); its edge is where the level falls to half the band's level.
    """
    sel = side * frel > BODY_HALF_WIDTH_HZ
    if not sel.any():
        return 0.0
    fr, tv, th, mk = side * frel[sel], tmax[sel], thr_f[sel], masked[sel]
    order = np.argsort(fr)
    fr, tv, th, mk = fr[order], tv[order], th[order], mk[order]
    above = (tv > th) & ~mk
    thr = float(th.min())
    start = int(np.argmax(~mk)) if (~mk).any() else mk.size  # first bin clear of the body's leakage
    if not above[: start + GAP_BINS + 1].any():
        return 0.0
    end, gap = -1, 0
    for i, a in enumerate(above):
        if mk[i] and i < start:
            continue  # inside the body line's leakage: neither band nor gap
        if a:
            end, gap = i, 0
        else:
            gap += 1
            if gap > GAP_BINS:
                break
    if end < 1 or np.count_nonzero(above[: end + 1]) < MIN_BAND_BINS:
        return 0.0  # one cell just past the body line's leakage is noise, not a flash band
    f_out = fr[end]
    band = (fr >= 0.3 * f_out) & (fr <= 0.7 * f_out)
    ref = np.median(tv[band]) if band.sum() >= 2 else tv[: end + 1].max()
    level = max(0.5 * ref, thr)
    idx = np.flatnonzero(tv[: end + 1] >= level)
    if idx.size == 0:
        return 0.0
    i = idx[-1]
    if i + 1 < fr.size and tv[i] > tv[i + 1]:  # linear interpolation to the level crossing
        return float(fr[i] + (tv[i] - level) / (tv[i] - tv[i + 1]) * (fr[i + 1] - fr[i]))
    return float(fr[i])


def microdoppler_features(x_kb: np.ndarray, spec: Spectrogram, prf_hz: float, wavelength_m: float,
                          noise_per_sample: float, el_rad: float, body_f_hz: float | None = None,
                          spectrum: tuple[np.ndarray, np.ndarray] | None = None) -> MicroFeatures:
    """Features of one target from its beamformed slow time (K, B) and Gabor spectrogram.

    ``body_f_hz``: the body Doppler when already measured (:func:`body_doppler_hz`), Hz;
    ``spectrum``: :func:`body_spectrum` of ``x_kb`` when already computed.
    """
    P, f_long = body_spectrum(x_kb, prf_hz, noise_per_sample) if spectrum is None else spectrum
    body_f = _body_doppler(P, prf_hz) if body_f_hz is None else float(body_f_hz)
    v_r = -body_f * wavelength_m / 2
    frel_long = _wrap(f_long - body_f, prf_hz)
    body_sel = np.abs(frel_long) <= 3 * prf_hz / P.size
    p_body = P[body_sel].sum()
    p_rest = P[~body_sel].sum()
    ratio_db = float(10 * np.log10((p_rest + 1e-30) / (p_body + 1e-30)))
    v_spread = float(np.sqrt((P * frel_long**2).sum() / max(P.sum(), 1e-30)) * wavelength_m / 2)
    noise_long = noise_per_sample * float(np.sum(hann_window(P.size) ** 2)) * x_kb.shape[1]
    bands = velocity_band_shares(P, frel_long, wavelength_m, noise_long)
    v_prof = velocity_profile(P, frel_long, wavelength_m, noise_long)

    S = spec.normalised  # noise mean 1 per cell
    F, T = S.shape
    frel = _wrap(spec.f_hz - body_f, prf_hz)
    looks = spec.looks
    thr = _cell_threshold(F * T, looks)
    tmax = S.max(axis=1)
    # the body line's own leakage through the Gaussian window is not micro-Doppler:
    # require the flash band to stand LEAK_MARGIN above it as well as above the noise
    kb_s = int(np.argmin(np.abs(frel)))
    leak = tmax[kb_s] * np.exp(-(2 * np.pi * frel * spec.sigma_s) ** 2)
    thr_f = np.maximum(thr, LEAK_MARGIN * leak)
    masked = LEAK_MARGIN * leak > thr
    tip_pos = _tip_edge(tmax, frel, +1.0, thr_f, masked)
    tip_neg = _tip_edge(tmax, frel, -1.0, thr_f, masked)
    tip = max(tip_pos, tip_neg)
    tip_speed = tip * wavelength_m / (2 * max(np.cos(el_rad), 0.2)) if tip > 0 else None

    lo = max(BODY_HALF_WIDTH_HZ, 0.25 * tip)
    hi = max(0.9 * tip, lo + 4 * BODY_HALF_WIDTH_HZ)
    pos = (frel >= lo) & (frel <= hi)
    neg = (frel <= -lo) & (frel >= -hi)
    e_pos = (S[pos] - 1).sum(axis=0)
    e_neg = (S[neg] - 1).sum(axis=0)
    env = e_pos + e_neg
    t = spec.t_s
    hop = float(t[1] - t[0]) if t.size > 1 else 1.0 / prf_hz
    d = env - env.mean()
    ep, en = e_pos - e_pos.mean(), e_neg - e_neg.mean()
    parity = float(ep @ en / max(np.sqrt((ep @ ep) * (en @ en)), 1e-30))

    # real cepstrum of the flash envelope
    n = 1 << int(np.ceil(np.log2(max(2 * d.size, 64))))
    E = np.fft.rfft(d * hann_window(d.size), n=n)
    mag2 = E.real**2 + E.imag**2
    ceps = np.fft.irfft(np.log(mag2 + 1e-12 * (mag2.max() + 1e-30)), n=n)[: d.size]
    q = np.arange(ceps.size) * hop
    q_lo, q_hi = 1.0 / FLASH_MAX_HZ, min(1.0 / FLASH_MIN_HZ, 0.45 * d.size * hop)
    rng_q = (q >= q_lo) & (q <= q_hi)
    n2 = 1 << 14  # zero-padded envelope spectrum: the rate refinement and the envelope profile
    df = 1.0 / (n2 * hop)
    mag = np.abs(np.fft.rfft(d * hann_window(d.size), n=n2)) if np.any(d != 0) else None
    floor = float(np.median(mag)) if mag is not None else 0.0
    flash = None
    prominence = 0.0
    periodicity = 0.0
    side_periodicity = 0.0
    confidence = 0.0
    support = 0.0
    if tip > 0 and rng_q.sum() >= 3 and np.any(d != 0):
        cq = ceps[rng_q]
        i = int(np.argmax(cq))
        prominence = float((cq[i] - np.median(cq)) / (np.std(cq) + 1e-12))
        f0 = 1.0 / q[rng_q][i]
        # refine on a zero-padded envelope spectrum: the cepstral rate and its octave
        # relatives, each within +-15 %, scored by subharmonic summation
        fmax = 0.5 / hop
        cands = [f0 * m for m in (1.0, 0.5, 2.0, 1.0 / 3.0, 3.0) if FLASH_MIN_HZ <= f0 * m <= FLASH_MAX_HZ]
        grid = np.concatenate([np.linspace(0.85 * c, 1.15 * c, 121) for c in cands])
        sc = shs(mag, df, grid, fmax)
        fr = float(grid[int(np.argmax(sc))])
        g2 = np.linspace(0.98 * fr, 1.02 * fr, 81)
        fr = float(g2[int(np.argmax(shs(mag, df, g2, fmax)))])
        fr, support = octave_check(mag, df, fr, fmax, floor)
        flash = fr
        lag = 1.0 / fr / hop
        periodicity = autocorr_at(d, lag)
        confidence = float(np.clip(min(periodicity / PERIODICITY_FULL, support), 0.0, 1.0))
        # even blade counts flash on both sides every 1/F; odd counts alternate, so each
        # side alone repeats only every 2/F
        side_periodicity = 0.5 * (autocorr_at(ep, lag) + autocorr_at(en, lag))
    return MicroFeatures(body_f, float(v_r), float(tip), tip_speed, flash, periodicity, parity, prominence,
                         ratio_db, v_spread, side_periodicity, t, env, q, ceps, confidence, None, bands,
                         v_prof, envelope_profile(mag, df), support)


def blade_count_and_rate(cls: str, feats: MicroFeatures) -> tuple[int | None, float | None]:
    """Blade count and rotation rate (rev/s) from the flash rate, parity and class.

    Even N flashes N Omega times per second (both sides at once); odd N 2 N Omega
    (alternating sides). Helicopters here have 2 or 3 blades, quadrotor rotors 2.
    """
    if cls == "bird" or feats.flash_rate_hz is None:
        return None, None
    if cls == "helicopter" and feats.side_periodicity < ODD_SIDE_PERIODICITY * feats.periodicity:
        return 3, feats.flash_rate_hz / 6.0
    return 2, feats.flash_rate_hz / 2.0
