"""One track: its Kalman state, hit and miss counts, and life-cycle state."""

from __future__ import annotations

import enum

import numpy as np

from services.camera.deepsort.detection import Detection, xyah_to_tlbr
from services.camera.deepsort.kalman_filter import KalmanFilter

__all__ = ["Track", "TrackState"]


class TrackState(enum.IntEnum):
    """Tentative until ``n_init`` consecutive hits, then confirmed; deleted when lost."""

    TENTATIVE = 1
    CONFIRMED = 2
    DELETED = 3


class Track:
    """A single target in the image.

    Attributes
    ----------
    mean, covariance : (8,) and (8, 8) Kalman state (see :mod:`kalman_filter`), at ``stamp_s``.
    track_id : unique, never reused by one tracker.
    hits : detections associated so far.
    misses : predictions since the last associated detection (0 right after an update).
    last_update_s : capture time of the last associated detection, seconds.
    stamp_s : time the state refers to (the last predict or update), seconds.
    features : appearance vectors collected since the last gallery refresh.
    class_probs : running mean of the associated detections' class probabilities.
    """

    def __init__(self, mean, covariance, track_id: int, n_init: int, max_age_s: float, stamp_s: float,
                 detection: Detection):
        self.mean = mean
        self.covariance = covariance
        self.track_id = int(track_id)
        self.hits = 1
        self.misses = 0
        self.last_update_s = float(stamp_s)
        self.stamp_s = float(stamp_s)
        self.state = TrackState.TENTATIVE if n_init > 1 else TrackState.CONFIRMED
        self.features: list[np.ndarray] = [] if detection.feature is None else [detection.feature]
        self.class_probs = detection.class_probs.copy()
        self._n_init = n_init
        self._max_age_s = float(max_age_s)

    def to_tlbr(self) -> np.ndarray:
        """Current box estimate (x1, y1, x2, y2) pixels."""
        return xyah_to_tlbr(self.mean[:4])

    def predict(self, kf: KalmanFilter, stamp_s: float) -> None:
        """Propagate the state to ``stamp_s`` (a new frame's capture time) and count a miss."""
        dt = float(stamp_s) - self.stamp_s
        self.mean, self.covariance = kf.predict(self.mean, self.covariance, dt)
        self.stamp_s = max(self.stamp_s, float(stamp_s))
        self.misses += 1

    def update(self, kf: KalmanFilter, detection: Detection) -> None:
        """Correct with an associated detection at the current ``stamp_s``."""
        self.mean, self.covariance = kf.update(self.mean, self.covariance, detection.to_xyah())
        if detection.feature is not None:
            self.features.append(detection.feature)
        self.hits += 1
        self.class_probs += (detection.class_probs - self.class_probs) / min(self.hits, 20)
        self.misses = 0
        self.last_update_s = self.stamp_s
        if self.state == TrackState.TENTATIVE and self.hits >= self._n_init:
            self.state = TrackState.CONFIRMED

    def mark_missed(self) -> None:
        """No detection this frame: a tentative track dies, a confirmed one after ``max_age_s``."""
        if self.state == TrackState.TENTATIVE or self.stamp_s - self.last_update_s > self._max_age_s:
            self.state = TrackState.DELETED

    def is_tentative(self) -> bool:
        return self.state == TrackState.TENTATIVE

    def is_confirmed(self) -> bool:
        return self.state == TrackState.CONFIRMED

    def is_deleted(self) -> bool:
        return self.state == TrackState.DELETED
