"""Association in indices: Hungarian matching, the matching cascade and the motion gate.

Every function returns ``(matches, unmatched_tracks, unmatched_detections)`` where
``matches`` is a list of ``(track_index, detection_index)`` pairs into the caller's lists.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.camera.deepsort.kalman_filter import CHI2INV95

__all__ = ["INFTY_COST", "gate_cost_matrix", "matching_cascade", "min_cost_matching"]

INFTY_COST = 1e5


def min_cost_matching(distance_metric, max_distance, tracks, detections, track_indices=None,
                      detection_indices=None):
    """Hungarian assignment of ``tracks[track_indices]`` to ``detections[detection_indices]``.

    Parameters
    ----------
    distance_metric : callable(tracks, detections, track_indices, detection_indices) -> cost matrix
        of shape (len(track_indices), len(detection_indices)).
    max_distance : pairs whose cost exceeds this are not matched.
    """
    track_indices = list(range(len(tracks))) if track_indices is None else list(track_indices)
    detection_indices = list(range(len(detections))) if detection_indices is None else list(detection_indices)
    if not track_indices or not detection_indices:
        return [], track_indices, detection_indices
    cost = distance_metric(tracks, detections, track_indices, detection_indices)
    cost = np.where(cost > max_distance, max_distance + 1e-5, cost)
    rows, cols = linear_sum_assignment(cost)
    matches, unmatched_tracks, unmatched_dets = [], [], []
    matched_rows, matched_cols = set(rows.tolist()), set(cols.tolist())
    for c, di in enumerate(detection_indices):
        if c not in matched_cols:
            unmatched_dets.append(di)
    for r, ti in enumerate(track_indices):
        if r not in matched_rows:
            unmatched_tracks.append(ti)
    for r, c in zip(rows, cols):
        if cost[r, c] > max_distance:
            unmatched_tracks.append(track_indices[r])
            unmatched_dets.append(detection_indices[c])
        else:
            matches.append((track_indices[r], detection_indices[c]))
    return matches, unmatched_tracks, unmatched_dets


def matching_cascade(distance_metric, max_distance, tracks, detections, track_indices=None,
                     detection_indices=None):
    """Match tracks level by level, the most recently updated first (DeepSORT's cascade).

    Levels are the distinct times of last update (``track.last_update_s``), newest first, so
    a track seen in the previous frame has priority over one that has been missing; with
    varying ``dt`` this is the seconds version of the reference's "frames since update".
    """
    track_indices = list(range(len(tracks))) if track_indices is None else list(track_indices)
    detection_indices = list(range(len(detections))) if detection_indices is None else list(detection_indices)
    unmatched_dets = list(detection_indices)
    matches = []
    levels = sorted({tracks[i].last_update_s for i in track_indices}, reverse=True)
    for level in levels:
        if not unmatched_dets:
            break
        level_tracks = [i for i in track_indices if tracks[i].last_update_s == level]
        m, _, unmatched_dets = min_cost_matching(distance_metric, max_distance, tracks, detections,
                                                  level_tracks, unmatched_dets)
        matches += m
    matched = {t for t, _ in matches}
    unmatched_tracks = [i for i in track_indices if i not in matched]
    return matches, unmatched_tracks, unmatched_dets


def gate_cost_matrix(kf, cost_matrix, tracks, detections, track_indices, detection_indices,
                     gated_cost=INFTY_COST, only_position=False, motion_weight=0.0):
    """Apply the Mahalanobis gate (chi-square 95 %) to an appearance cost matrix, in place.

    With ``motion_weight`` = lambda > 0 the surviving entries become the paper's linear
    weighting ``lambda * d_motion + (1 - lambda) * d_appearance``, with ``d_motion`` the
    squared Mahalanobis distance divided by the gate (so both terms lie in [0, 1]-ish).
    """
    gate = CHI2INV95[2 if only_position else 4]
    if len(detection_indices) == 0:
        return cost_matrix
    measurements = np.asarray([detections[i].to_xyah() for i in detection_indices])
    for row, ti in enumerate(track_indices):
        t = tracks[ti]
        d2 = kf.gating_distance(t.mean, t.covariance, measurements, only_position)
        if motion_weight > 0.0:
            cost_matrix[row] = motion_weight * (d2 / gate) + (1.0 - motion_weight) * cost_matrix[row]
        cost_matrix[row, d2 > gate] = gated_cost
    return cost_matrix
