"""Appearance association: cosine distance to a per-track gallery of feature vectors."""

from __future__ import annotations

import numpy as np

__all__ = ["NearestNeighborDistanceMetric", "cosine_distance"]


def cosine_distance(a, b, data_is_normalized: bool = False) -> np.ndarray:
    """Pairwise ``1 - cos`` between rows of (N, D) ``a`` and (M, D) ``b`` -> (N, M), in [0, 2]."""
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    if not data_is_normalized:
        a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
        b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    return 1.0 - a @ b.T


class NearestNeighborDistanceMetric:
    """Smallest cosine distance from a detection to any stored sample of a track.

    Parameters
    ----------
    matching_threshold : distances above this are treated as no match.
    budget : samples kept per track (newest first out of the gallery when full); None keeps all.
    """

    def __init__(self, matching_threshold: float, budget: int | None = 50):
        self.matching_threshold = float(matching_threshold)
        self.budget = budget
        self.samples: dict[int, list[np.ndarray]] = {}

    def partial_fit(self, features, targets, active_targets) -> None:
        """Add features of ``targets`` (track ids) and forget tracks not in ``active_targets``."""
        for feature, target in zip(features, targets):
            gallery = self.samples.setdefault(int(target), [])
            gallery.append(np.asarray(feature, np.float32))
            if self.budget is not None and len(gallery) > self.budget:
                del gallery[: len(gallery) - self.budget]
        active = {int(t) for t in active_targets}
        self.samples = {k: v for k, v in self.samples.items() if k in active}

    def distance(self, features, targets) -> np.ndarray:
        """(len(targets), len(features)) matrix of nearest-sample cosine distances.

        A track with an empty gallery gets the threshold + 1 (no appearance evidence).
        """
        features = np.asarray(features, np.float32)
        cost = np.full((len(targets), len(features)), self.matching_threshold + 1.0)
        for i, target in enumerate(targets):
            gallery = self.samples.get(int(target))
            if gallery:
                cost[i, :] = cosine_distance(np.asarray(gallery), features, data_is_normalized=True).min(axis=0)
        return cost
