"""One detection in one frame, in the box conventions the tracker needs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Detection", "tlbr_to_xyah", "xyah_to_tlbr"]


def tlbr_to_xyah(tlbr_px) -> np.ndarray:
    """(x1, y1, x2, y2) pixels -> (cx, cy, aspect w/h, h); works on (4,) or (N, 4)."""
    b = np.asarray(tlbr_px, float)
    w = b[..., 2] - b[..., 0]
    h = np.maximum(b[..., 3] - b[..., 1], 1e-6)
    return np.stack([b[..., 0] + w / 2, b[..., 1] + h / 2, w / h, h], axis=-1)


def xyah_to_tlbr(xyah) -> np.ndarray:
    """(cx, cy, aspect, h) -> (x1, y1, x2, y2) pixels; works on (4,) or (N, 4)."""
    m = np.asarray(xyah, float)
    w = m[..., 2] * m[..., 3]
    h = m[..., 3]
    return np.stack([m[..., 0] - w / 2, m[..., 1] - h / 2, m[..., 0] + w / 2, m[..., 1] + h / 2], axis=-1)


@dataclass
class Detection:
    """A detector output prepared for tracking.

    Attributes
    ----------
    tlbr_px : (4,) ndarray, box x1, y1, x2, y2 in source-image pixels.
    score : detection score in [0, 1].
    class_probs : (C,) ndarray, class probabilities (in the detector card's class order).
    feature : (D,) ndarray, L2-normalised appearance vector, or None (motion only).
    """

    tlbr_px: np.ndarray
    score: float
    class_probs: np.ndarray
    feature: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.tlbr_px = np.asarray(self.tlbr_px, float).reshape(4)
        self.class_probs = np.asarray(self.class_probs, float).ravel()
        if self.feature is not None:
            self.feature = np.asarray(self.feature, np.float32).ravel()

    def to_xyah(self) -> np.ndarray:
        """(cx, cy, aspect w/h, h), the Kalman measurement, pixels."""
        return tlbr_to_xyah(self.tlbr_px)
