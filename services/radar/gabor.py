"""Gabor transform: a Gaussian-window short-time Fourier transform of slow-time signals.

Uses :class:`scipy.signal.ShortTimeFFT` (the maintained STFT implementation). The window
is defined in seconds so that every radar gets the same time/Doppler resolution:
standard deviation ``GABOR_SIGMA_S`` (time resolution well below the shortest blade-flash
period, ~3 ms), hop ``GABOR_HOP_S``. Spectrogram values are unscaled ``|STFT|^2``, so white
noise of per-sample power ``s2`` has mean ``s2 * sum(w^2)`` in every cell. Pure scipy.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.fft
import scipy.signal

__all__ = [
    "GABOR_HOP_S",
    "GABOR_SIGMA_S",
    "Spectrogram",
    "gabor_spectrogram",
    "gabor_transform",
    "stft_frames_power",
]

GABOR_SIGMA_S = 0.25e-3
GABOR_HOP_S = 0.25e-3


@lru_cache(maxsize=16)
def gabor_transform(prf_hz: float, sigma_s: float = GABOR_SIGMA_S, hop_s: float = GABOR_HOP_S
                    ) -> scipy.signal.ShortTimeFFT:
    """The ShortTimeFFT object for a slow-time rate ``prf_hz`` (cached)."""
    sigma = sigma_s * prf_hz
    nwin = max(8, round(8 * sigma) | 1)  # +-4 sigma: truncation sidelobes below -60 dB
    win = scipy.signal.windows.gaussian(nwin, std=sigma, sym=True)
    mfft = 1 << int(np.ceil(np.log2(nwin)))
    hop = max(1, round(hop_s * prf_hz))
    return scipy.signal.ShortTimeFFT(win, hop, fs=prf_hz, fft_mode="centered", mfft=mfft)


class Spectrogram:
    """Power spectrogram ``power`` (F, T) of one target, Doppler axis ``f_hz`` (F,), times ``t_s`` (T,).

    ``noise_cell`` is the mean noise power per cell (so ``power / noise_cell`` has noise mean 1);
    a line at Doppler f0 leaks into f as ``exp(-(2 pi (f - f0) sigma_s)^2)`` of its peak.
    """

    def __init__(self, power: np.ndarray, f_hz: np.ndarray, t_s: np.ndarray, noise_cell: float, looks: int,
                 sigma_s: float = GABOR_SIGMA_S):
        self.power, self.f_hz, self.t_s, self.noise_cell, self.looks = power, f_hz, t_s, noise_cell, looks
        self.sigma_s = sigma_s  # the Gaussian window's standard deviation, seconds

    @property
    def normalised(self) -> np.ndarray:
        return self.power / self.noise_cell


def stft_frames_power(sft: scipy.signal.ShortTimeFFT, x: np.ndarray, p0: int, p1: int) -> np.ndarray:
    """``|sft.stft(x, p0, p1)|^2`` for (..., K) signals, as one batched FFT.

    ``ShortTimeFFT.stft`` computes one FFT per frame in a Python loop (13 ms for a
    demo-radar target on the 2-core machine); this takes the same frames (same window,
    hop, border handling and centred frequency axis) with a strided view and one FFT
    call. ``tests/unit/test_radar_chain.py`` checks that both agree.
    """
    n = x.shape[-1]
    k0 = p0 * sft.hop - sft.m_num_mid
    k1 = (p1 - 1) * sft.hop - sft.m_num_mid + sft.m_num
    pad = [(0, 0)] * (x.ndim - 1) + [(max(-k0, 0), max(k1 - n, 0))]
    x1 = np.pad(x[..., max(k0, 0): min(k1, n)], pad)
    frames = np.lib.stride_tricks.sliding_window_view(x1, sft.m_num, axis=-1)[..., :: sft.hop, :][..., : p1 - p0, :]
    F = scipy.fft.fft(frames * sft.win.astype(np.float32), n=sft.mfft, axis=-1)
    F = scipy.fft.fftshift(F, axes=-1)  # 'centered' mode
    P = F.real**2 + F.imag**2
    return np.swapaxes(P, -1, -2)  # (..., F, T) like ShortTimeFFT


def gabor_spectrogram(x_kb: np.ndarray, prf_hz: float, noise_per_sample: float) -> Spectrogram:
    """Sum over bins of the Gabor spectrograms of (K, B) slow-time signals.

    Only frames whose window lies wholly inside the dwell are kept.
    """
    sft = gabor_transform(float(prf_hz))
    K = x_kb.shape[0]
    p0 = sft.lower_border_end[1]
    p1 = sft.upper_border_begin(K)[1]
    if p1 <= p0:
        p0, p1 = sft.p_min, sft.p_max(K)
    S = stft_frames_power(sft, np.ascontiguousarray(x_kb.T), p0, p1).sum(axis=0)  # (F, T)
    t = sft.t(K, p0=p0, p1=p1)
    noise_cell = noise_per_sample * float(np.sum(sft.win**2)) * x_kb.shape[1]
    return Spectrogram(S, sft.f, t, noise_cell, x_kb.shape[1])
