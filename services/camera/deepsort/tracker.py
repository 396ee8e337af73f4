"""The multi-target tracker: owns the tracks and the id counter (DeepSORT's association)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.camera.deepsort import iou_matching, linear_assignment
from services.camera.deepsort.detection import Detection, xyah_to_tlbr
from services.camera.deepsort.kalman_filter import CHI2INV95, KalmanFilter, KalmanParams
from services.camera.deepsort.nn_matching import NearestNeighborDistanceMetric
from services.camera.deepsort.track import Track, TrackState

__all__ = ["Tracker", "TrackerParams"]


@dataclass(frozen=True)
class TrackerParams:
    """Tracker settings (seconds, not frames).

    Attributes
    ----------
    max_cosine_distance : appearance gate of the cascade (cosine distance).
    nn_budget : gallery size per track.
    max_iou_distance : ``1 - IoU`` gate of the second (IoU) stage.
    max_age_s : a confirmed track with no detection for longer than this is deleted.
    n_init : consecutive hits that confirm a tentative track.
    motion_weight : lambda of the paper's linear weighting (0 = appearance cost, gated by motion,
        as the reference implementation does).
    use_appearance : False runs the cascade on the Mahalanobis distance alone (SORT-like
        baseline; also used automatically when detections carry no feature).
    duplicate_iou : two confirmed tracks whose boxes overlap by at least this IoU now and
        ``duplicate_lookahead_s`` ahead at their own velocities are one object: the younger is
        merged into the older (0 turns this off; not in the reference implementation).
    duplicate_lookahead_s : seconds.
    kalman : noise model of the box filter.
    """

    max_cosine_distance: float = 0.25
    nn_budget: int | None = 50
    max_iou_distance: float = 0.7
    max_age_s: float = 3.0
    n_init: int = 3
    motion_weight: float = 0.0
    use_appearance: bool = True
    duplicate_iou: float = 0.5
    duplicate_lookahead_s: float = 0.5
    kalman: KalmanParams = field(default_factory=KalmanParams)


class Tracker:
    """DeepSORT: Kalman prediction, appearance cascade gated by Mahalanobis, IoU for the rest.

    Call :meth:`step` once per frame with that frame's detections and capture time, or
    :meth:`predict` then :meth:`update` as the reference does.
    """

    def __init__(self, params: TrackerParams | None = None, metric: NearestNeighborDistanceMetric | None = None,
                 kf: KalmanFilter | None = None):
        self.params = params or TrackerParams()
        self.kf = kf or KalmanFilter(self.params.kalman)
        self.metric = metric or NearestNeighborDistanceMetric(self.params.max_cosine_distance,
                                                              self.params.nn_budget)
        self.tracks: list[Track] = []
        self._next_id = 1
        self._stamp_s: float | None = None

    # -- per frame -----------------------------------------------------------------
    def predict(self, stamp_s: float) -> None:
        """Propagate every track to the capture time ``stamp_s`` (seconds)."""
        if self._stamp_s is not None and stamp_s < self._stamp_s:
            stamp_s = self._stamp_s  # an out-of-order frame is treated as simultaneous
        self._stamp_s = float(stamp_s)
        for t in self.tracks:
            t.predict(self.kf, self._stamp_s)

    def update(self, detections: list[Detection]) -> list[int | None]:
        """Associate this frame's detections and manage the track life cycle.

        Returns
        -------
        list, one entry per detection: the id of the *confirmed* track it was assigned to,
        or None (unassigned, or its track is still tentative).
        """
        if self._stamp_s is None:
            raise RuntimeError("call predict(stamp_s) before update()")
        matches, unmatched_tracks, unmatched_dets = self._match(detections)
        for ti, di in matches:
            self.tracks[ti].update(self.kf, detections[di])
        for ti in unmatched_tracks:
            self.tracks[ti].mark_missed()
        detection_of = dict(matches)  # track index -> its detection this frame
        if self.params.duplicate_iou > 0:
            self._merge_duplicates(detection_of, detections)
        for di in unmatched_dets:
            self._initiate(detections[di])
        assigned: list[int | None] = [None] * len(detections)
        for ti, di in detection_of.items():
            t = self.tracks[ti]
            if t.is_confirmed():
                assigned[di] = t.track_id
        self.tracks = [t for t in self.tracks if not t.is_deleted()]
        self._refresh_gallery()
        return assigned

    def step(self, detections: list[Detection], stamp_s: float) -> list[int | None]:
        """``predict(stamp_s)`` then ``update(detections)``."""
        self.predict(stamp_s)
        return self.update(detections)

    # -- internals -------------------------------------------------------------------
    def _refresh_gallery(self) -> None:
        active = [t.track_id for t in self.tracks if t.is_confirmed()]
        features, targets = [], []
        for t in self.tracks:
            if t.is_confirmed():
                features += t.features
                targets += [t.track_id] * len(t.features)
            t.features = [] if t.is_confirmed() else t.features
        self.metric.partial_fit(features, targets, active)

    def _gated_metric(self, tracks, dets, track_indices, detection_indices):
        appearance = self.params.use_appearance and all(dets[i].feature is not None for i in detection_indices)
        if appearance:
            features = np.asarray([dets[i].feature for i in detection_indices])
            targets = [tracks[i].track_id for i in track_indices]
            cost = self.metric.distance(features, targets)
            return linear_assignment.gate_cost_matrix(self.kf, cost, tracks, dets, track_indices, detection_indices,
                                                      motion_weight=self.params.motion_weight)
        return self._motion_metric(tracks, dets, track_indices, detection_indices)

    def _motion_metric(self, tracks, dets, track_indices, detection_indices):
        """Squared Mahalanobis distance / chi-square 95 % gate; ``INFTY_COST`` outside the gate."""
        gate = CHI2INV95[4]
        meas = np.asarray([dets[i].to_xyah() for i in detection_indices])
        cost = np.empty((len(track_indices), len(detection_indices)))
        for row, ti in enumerate(track_indices):
            d2 = self.kf.gating_distance(tracks[ti].mean, tracks[ti].covariance, meas)
            cost[row] = np.where(d2 > gate, linear_assignment.INFTY_COST, d2 / gate)
        return cost

    def _match(self, detections):
        confirmed = [i for i, t in enumerate(self.tracks) if t.is_confirmed()]
        unconfirmed = [i for i, t in enumerate(self.tracks) if not t.is_confirmed()]
        max_cascade = self.params.max_cosine_distance if self.params.use_appearance else 1.0
        if detections and any(d.feature is None for d in detections):
            max_cascade = 1.0
        matches_a, unmatched_a, unmatched_dets = linear_assignment.matching_cascade(
            self._gated_metric, max_cascade, self.tracks, detections, confirmed)
        iou_candidates = unconfirmed + [k for k in unmatched_a if self.tracks[k].misses == 1]
        unmatched_a = [k for k in unmatched_a if self.tracks[k].misses != 1]
        matches_b, unmatched_b, unmatched_dets = linear_assignment.min_cost_matching(
            iou_matching.iou_cost, self.params.max_iou_distance, self.tracks, detections, iou_candidates,
            unmatched_dets)
        # Small UAV boxes move more than their own size per frame, so a new track (zero velocity,
        # wide velocity prior) rarely overlaps its next detection: tentative tracks left over get
        # one more chance on the Mahalanobis distance alone (not in the reference implementation).
        tentative_left = [k for k in unmatched_b if self.tracks[k].is_tentative()]
        matches_c, unmatched_c, unmatched_dets = linear_assignment.min_cost_matching(
            self._motion_metric, 1.0, self.tracks, detections, tentative_left, unmatched_dets)
        unmatched_b = [k for k in unmatched_b if k not in tentative_left] + unmatched_c
        return matches_a + matches_b + matches_c, list(set(unmatched_a + unmatched_b)), unmatched_dets

    def _merge_duplicates(self, detection_of: dict[int, int], detections: list[Detection]) -> None:
        """Delete the younger of two confirmed tracks that are one object (``duplicate_iou`` now and
        ``duplicate_lookahead_s`` ahead); the older takes the younger's detection of this frame if it had
        none. Two tracks on one target otherwise take its detection in turns, each switch a new identity;
        targets that cross overlap only briefly, since their velocities differ."""
        live = [i for i, t in enumerate(self.tracks) if t.is_confirmed()]
        if len(live) < 2:
            return
        dt, thr = self.params.duplicate_lookahead_s, self.params.duplicate_iou
        now = np.array([self.tracks[i].to_tlbr() for i in live])
        ahead = np.array([xyah_to_tlbr(self.tracks[i].mean[:4] + dt * self.tracks[i].mean[4:8]) for i in live])
        for a in range(len(live) - 1):
            old = self.tracks[live[a]]
            if not old.is_confirmed():  # merged into an older one already
                continue
            same = (iou_matching.iou(now[a], now[a + 1:]) >= thr) & (iou_matching.iou(ahead[a], ahead[a + 1:]) >= thr)
            for b in a + 1 + np.flatnonzero(same):  # tracks are appended: a later index is a younger track
                young = self.tracks[live[b]]
                if not young.is_confirmed():
                    continue
                di = detection_of.pop(live[b], None)
                if di is not None and live[a] not in detection_of:
                    old.update(self.kf, detections[di])
                    detection_of[live[a]] = di
                young.state = TrackState.DELETED

    def _initiate(self, detection: Detection) -> None:
        mean, cov = self.kf.initiate(detection.to_xyah())
        self.tracks.append(Track(mean, cov, self._next_id, self.params.n_init, self.params.max_age_s,
                                 self._stamp_s, detection))
        self._next_id += 1
