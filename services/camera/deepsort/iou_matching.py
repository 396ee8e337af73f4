"""Intersection-over-union cost between track boxes and detection boxes."""

from __future__ import annotations

import numpy as np

from services.camera.deepsort.linear_assignment import INFTY_COST

__all__ = ["iou", "iou_cost"]


def iou(tlbr_px, candidates_tlbr_px) -> np.ndarray:
    """IoU of one (4,) box with (N, 4) candidate boxes (x1, y1, x2, y2 pixels) -> (N,)."""
    b = np.asarray(tlbr_px, float)
    c = np.atleast_2d(np.asarray(candidates_tlbr_px, float))
    x1 = np.maximum(b[0], c[:, 0])
    y1 = np.maximum(b[1], c[:, 1])
    x2 = np.minimum(b[2], c[:, 2])
    y2 = np.minimum(b[3], c[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_b = (b[2] - b[0]) * (b[3] - b[1])
    area_c = (c[:, 2] - c[:, 0]) * (c[:, 3] - c[:, 1])
    return inter / np.maximum(area_b + area_c - inter, 1e-12)


def iou_cost(tracks, detections, track_indices=None, detection_indices=None) -> np.ndarray:
    """Cost ``1 - IoU`` (tracks x detections); tracks not updated last frame get ``INFTY_COST``.

    Signature of a distance metric for :func:`linear_assignment.min_cost_matching`.
    """
    track_indices = np.arange(len(tracks)) if track_indices is None else track_indices
    detection_indices = np.arange(len(detections)) if detection_indices is None else detection_indices
    cost = np.zeros((len(track_indices), len(detection_indices)))
    if len(detection_indices) == 0:
        return cost
    cand = np.asarray([detections[i].tlbr_px for i in detection_indices])
    for row, ti in enumerate(track_indices):
        t = tracks[ti]
        if t.misses > 1:
            cost[row, :] = INFTY_COST
            continue
        cost[row, :] = 1.0 - iou(t.to_tlbr(), cand)
    return cost
