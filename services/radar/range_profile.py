"""Range profile (the paper's "one-dimensional image"): window + FFT along fast time.

Bin k of the complex beat spectrum is beat frequency k fs / N, i.e. range
``range_offset_m + k * c / (2 S N / fs)`` (see :meth:`Dwell.range_axis_m`). Pure scipy.
"""

from __future__ import annotations

import numpy as np
import scipy.fft
import scipy.signal

__all__ = ["fast_time_window", "range_fft"]


def fast_time_window(n: int) -> np.ndarray:
    """Hann window (n,), float32."""
    return scipy.signal.windows.hann(n, sym=False).astype(np.float32)


def range_fft(samples: np.ndarray, workers: int | None = None) -> np.ndarray:
    """(M, K, N) beat samples -> (M, K, N) complex64 range spectra (bin k = beat k fs / N)."""
    w = fast_time_window(samples.shape[-1])
    # the windowed copy is a temporary: transform it in place (one pass less over the dwell)
    return scipy.fft.fft(samples * w, axis=-1, workers=workers, overwrite_x=True).astype(np.complex64, copy=False)
