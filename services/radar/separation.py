"""Target separation: the slow-time signals of each detected target's range bins.

Two targets at different ranges occupy different bins of the range profile, so each
gets its own (channels, chirps, bins) block; everything downstream (direction,
micro-Doppler) sees one target at a time. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from services.radar.detection import RangeDetection

__all__ = ["beamform", "slow_time_signals"]


def slow_time_signals(spectra: np.ndarray, det: RangeDetection) -> np.ndarray:
    """(M, K, N) clutter-suppressed range spectra -> (M, K, B) slow time of the target's B bins."""
    return spectra[:, :, list(det.bins)]


def beamform(signals: np.ndarray, channel_phase_rad: np.ndarray) -> np.ndarray:
    """Coherent sum over channels steered by the measured phases: (M, K, B) -> (K, B).

    ``channel_phase_rad`` (M,) is each channel's phase relative to channel 0.
    """
    w = np.exp(-1j * channel_phase_rad).astype(np.complex64)
    return np.einsum("m,mkb->kb", w, signals)
