"""Rays -> 3D point: the paper's two-camera intersection, generalised to N rays.

Two noisy rays are skew lines; the estimate is the point that minimises the weighted sum
of squared perpendicular distances to every ray (for two equally weighted rays, the
midpoint of their common perpendicular). Each ray's weight is 1 / (range * sigma_rad)^2,
so the returned covariance is the one pixel noise predicts. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Triangulation", "triangulate_rays", "closest_points_two_rays"]


@dataclass(frozen=True)
class Triangulation:
    """Result of :func:`triangulate_rays`.

    Attributes
    ----------
    p_enu_m : (3,) point, site ENU metres.
    cov_enu_m2 : (3, 3) covariance, square metres.
    miss_m : float, RMS perpendicular distance from the point to the rays, metres.
    gap_m : float, for two rays the length of the common perpendicular; for N rays the
        largest point-to-ray distance times two.
    ranges_m : (N,) distance along each ray to the foot of the perpendicular.
    valid : bool, False when the point is behind a camera or the rays are parallel.
    """

    p_enu_m: np.ndarray
    cov_enu_m2: np.ndarray
    miss_m: float
    gap_m: float
    ranges_m: np.ndarray
    valid: bool


def closest_points_two_rays(o1, d1, o2, d2) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Closest points of two lines o + t d (unit d).

    Returns (p1, p2, t1, t2); ``|p1 - p2|`` is the miss distance. Parallel lines give
    t1 = t2 = nan.
    """
    o1, d1, o2, d2 = (np.asarray(a, float) for a in (o1, d1, o2, d2))
    w0 = o1 - o2
    b = float(d1 @ d2)
    d = float(d1 @ w0)
    e = float(d2 @ w0)
    den = 1.0 - b * b
    if den < 1e-12:
        return o1, o2, float("nan"), float("nan")
    t1 = (b * e - d) / den
    t2 = (e - b * d) / den
    return o1 + t1 * d1, o2 + t2 * d2, t1, t2


def triangulate_rays(origins_enu_m, dirs_enu, sigma_rad=None, min_range_m: float = 0.1) -> Triangulation:
    """Least-squares intersection of N >= 2 rays.

    Parameters
    ----------
    origins_enu_m : (N, 3) ray origins in the site ENU frame, metres.
    dirs_enu : (N, 3) ray directions (normalised here).
    sigma_rad : (N,) or scalar, 1-sigma angular noise of each ray, radians (default 1 mrad).
    min_range_m : a foot of perpendicular closer than this (or behind the origin) marks
        the result invalid.
    """
    o = np.atleast_2d(np.asarray(origins_enu_m, float))
    d = np.atleast_2d(np.asarray(dirs_enu, float))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    n = len(d)
    if n < 2:
        raise ValueError("triangulation needs at least two rays")
    sig = np.broadcast_to(np.asarray(1e-3 if sigma_rad is None else sigma_rad, float), (n,))
    projs = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # (N, 3, 3) perpendicular projectors

    # first pass: unweighted, to know each ray's range for the weights
    A = projs.sum(0)
    bvec = np.einsum("nij,nj->i", projs, o)
    if np.linalg.cond(A) > 1e10:
        nan3 = np.full(3, np.nan)
        return Triangulation(nan3, np.full((3, 3), np.inf), float("inf"), float("inf"), np.full(n, np.nan), False)
    p = np.linalg.solve(A, bvec)
    for _ in range(2):
        ranges = np.einsum("ni,ni->n", p - o, d)
        r_eff = np.maximum(np.abs(ranges), min_range_m)
        w = 1.0 / (r_eff * sig) ** 2
        Aw = np.einsum("n,nij->ij", w, projs)
        bw = np.einsum("n,nij,nj->i", w, projs, o)
        p = np.linalg.solve(Aw, bw)
    ranges = np.einsum("ni,ni->n", p - o, d)
    perp = p - o - ranges[:, None] * d
    dist = np.linalg.norm(perp, axis=1)
    miss = float(np.sqrt(np.mean(dist**2)))
    if n == 2:
        p1, p2, _, _ = closest_points_two_rays(o[0], d[0], o[1], d[1])
        gap = float(np.linalg.norm(p1 - p2))
    else:
        gap = float(2.0 * dist.max())
    cov = np.linalg.inv(Aw)
    cov = 0.5 * (cov + cov.T)
    valid = bool(np.all(ranges > min_range_m))
    return Triangulation(p, cov, miss, gap, ranges, valid)
