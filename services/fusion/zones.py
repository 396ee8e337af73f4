"""Zone geometry: probability that a track is inside each zone, approach and time to entry.

Zones are prisms in the site ENU frame (:func:`compile_zones` converts the site file's
WGS84 polygons and heights once): a horizontal polygon between ``floor_z_m`` and
``ceiling_z_m`` (ENU ``z``, metres above the site origin). Everything is vectorised over
tracks x zones x edges (zones padded to the largest edge count); pure numpy/scipy.

**Probability inside** (:func:`inside_probability`), from the track's position mean
``p_enu_m`` (T, 3) and covariance ``cov_enu_m2`` (T, 3, 3): the horizontal part is the
Gaussian probability of lying on the inner side of the *nearest* edge (signed distance d
to the polygon's boundary, positive inside, over the 1-sigma spread along that edge's
normal: ``Phi(d / sigma_n)``), exact for a half-plane and a fair approximation elsewhere
(near a vertex it overstates the probability of an outside point by at most the second
edge's share; zones are tens of metres across, track sigmas metres); the vertical part is
``Phi((ceiling - z) / sigma_z) - Phi((floor - z) / sigma_z)``; the two are multiplied
(horizontal and vertical errors taken as independent).

**Bearing-only tracks** (:func:`ray_inside_fraction`): the share of ``RAY_SAMPLES`` points
along the ray from ``RAY_NEAR_M`` to the zone's ``camera_range_m`` that lie inside; 1 means
the whole segment is inside.

**Approach** (:func:`time_to_entry_s`): the first time ``t > 0`` at which ``p + v t`` crosses
an edge of the polygon with ``z + v_z t`` inside the height band (inf if never).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from common.config import SiteConfig
from common.zones_config import prism_enu

__all__ = ["RAY_NEAR_M", "RAY_SAMPLES", "ZoneGeometry", "compile_zones", "inside_probability",
           "ray_inside_fraction", "time_to_entry_s"]

RAY_NEAR_M = 5.0     # a bearing-only ray segment starts this far from the camera, metres
RAY_SAMPLES = 16     # points along it
MIN_SIGMA_M = 0.05   # no track is known better than this (avoids 0 / 0 on a synthetic exact track)


@dataclass(frozen=True)
class ZoneGeometry:
    """Compiled zones, Z of them, edges padded to E.

    a_m, b_m : (Z, E, 2) edge start and end points, ENU east/north metres (padding: repeats
        the first edge, masked out by ``valid``); valid : (Z, E) bool.
    floor_z_m, ceiling_z_m : (Z,) ENU z of the zone's floor and ceiling, metres.
    approach_m, camera_range_m : (Z,) metres. centroid_enu_m : (Z, 2). names : Z names.
    """

    names: tuple[str, ...]
    a_m: np.ndarray
    b_m: np.ndarray
    valid: np.ndarray
    floor_z_m: np.ndarray
    ceiling_z_m: np.ndarray
    approach_m: np.ndarray
    camera_range_m: np.ndarray
    centroid_enu_m: np.ndarray
    polygons_enu_m: tuple[np.ndarray, ...]
    ab_x: np.ndarray = None      # (Z, E) edge vectors, their 1 / length^2, 1 / slope (dx / dy: inf when
    ab_y: np.ndarray = None      # horizontal, where no crossing is counted), unit normals: derived
    inv_len2: np.ndarray = None
    slope_inv: np.ndarray = None
    perp_x: np.ndarray = None
    perp_y: np.ndarray = None

    def __post_init__(self):
        ab = self.b_m - self.a_m
        n = np.maximum(np.hypot(ab[..., 0], ab[..., 1]), 1e-12)
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.where(np.abs(ab[..., 1]) > 0, ab[..., 0] / ab[..., 1], 0.0)
        for name, v in (("ab_x", ab[..., 0]), ("ab_y", ab[..., 1]), ("inv_len2", 1.0 / (n * n)),
                        ("slope_inv", slope), ("perp_x", -ab[..., 1] / n), ("perp_y", ab[..., 0] / n)):
            object.__setattr__(self, name, v)

    def __len__(self) -> int:
        return len(self.names)


def _centroid(poly: np.ndarray) -> np.ndarray:
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    a = c.sum() / 2
    return np.array([((x + x1) * c).sum() / (6 * a), ((y + y1) * c).sum() / (6 * a)])


def compile_zones(site: SiteConfig) -> ZoneGeometry:
    """The site's ``[[zones]]`` as padded ENU arrays (WGS84 vertices via pymap3d from the origin)."""
    prisms = [prism_enu(z, site.site.origin) for z in site.zones]
    polys = [p for p, _, _ in prisms]
    n_e = max((len(p) for p in polys), default=1)
    z_n = len(polys)
    a = np.zeros((z_n, n_e, 2))
    b = np.zeros((z_n, n_e, 2))
    valid = np.zeros((z_n, n_e), bool)
    floor, ceil = np.zeros(z_n), np.zeros(z_n)
    for i, (p, floor_z, ceil_z) in enumerate(prisms):
        k = len(p)
        a[i, :k], b[i, :k], valid[i, :k] = p, np.roll(p, -1, axis=0), True
        a[i, k:], b[i, k:] = p[0], np.roll(p, -1, axis=0)[0]
        floor[i], ceil[i] = floor_z, ceil_z
    return ZoneGeometry(
        names=tuple(z.name for z in site.zones), a_m=a, b_m=b, valid=valid, floor_z_m=floor, ceiling_z_m=ceil,
        approach_m=np.array([z.approach_m for z in site.zones], float),
        camera_range_m=np.array([z.camera_range_m for z in site.zones], float),
        centroid_enu_m=np.array([_centroid(p) for p in polys]).reshape(z_n, 2), polygons_enu_m=tuple(polys))


def _edges(g: ZoneGeometry, xy: np.ndarray):
    """Per point (..., 2) and zone: inside parity, distance to the nearest edge, unit normal towards the point.

    Returns inside (..., Z) bool, dist (..., Z) to the nearest valid edge, normal (..., Z, 2).
    """
    px, py = xy[..., 0, None, None], xy[..., 1, None, None]   # (..., 1, 1)
    ax, ay, ex, ey = g.a_m[..., 0], g.a_m[..., 1], g.ab_x, g.ab_y  # (Z, E)
    apx, apy = px - ax, py - ay                                   # (..., Z, E)
    u = np.clip((apx * ex + apy * ey) * g.inv_len2, 0.0, 1.0)
    dx, dy = apx - u * ex, apy - u * ey                           # point minus its closest point on the edge
    d2 = np.where(g.valid, dx * dx + dy * dy, np.inf)
    crosses = (ay > py) != (g.b_m[..., 1] > py)
    crosses &= px < ax + (py - ay) * g.slope_inv
    inside = (np.count_nonzero(crosses & g.valid, axis=-1) % 2) == 1
    shape, n_e = d2.shape[:-1], d2.shape[-1]
    k = np.argmin(d2, axis=-1).ravel()                            # nearest edge per zone
    rows = np.arange(k.size)

    def pick(a):  # a[..., k] without take_along_axis's dtype checks (the hot path)
        return np.broadcast_to(a, d2.shape).reshape(-1, n_e)[rows, k].reshape(shape)

    d_near = np.sqrt(pick(d2))
    nx, ny = pick(dx), pick(dy)
    on_edge = d_near <= 1e-9                                      # on the edge: the edge's own normal
    if on_edge.any():
        nx = np.where(on_edge, pick(g.perp_x), nx)
        ny = np.where(on_edge, pick(g.perp_y), ny)
    norm = np.maximum(np.hypot(nx, ny), 1e-12)
    return inside, d_near, np.stack([nx / norm, ny / norm], -1)


def inside_probability(g: ZoneGeometry, p_enu_m: np.ndarray, cov_enu_m2: np.ndarray):
    """Probability of each track being inside each zone, and its signed horizontal distance.

    p_enu_m : (T, 3) position means, ENU metres; cov_enu_m2 : (T, 3, 3) covariances, m^2.
    Returns (p_inside (T, Z) in [0, 1], signed_dist_m (T, Z): to the boundary, positive inside).
    """
    p = np.asarray(p_enu_m, float).reshape(-1, 3)
    cov = np.asarray(cov_enu_m2, float).reshape(-1, 3, 3)
    inside, dist, n = _edges(g, p[:, :2])                           # (T, Z), (T, Z), (T, Z, 2)
    nx, ny = n[..., 0], n[..., 1]
    var_n = (cov[:, 0, 0, None] * nx * nx + 2.0 * cov[:, 0, 1, None] * nx * ny + cov[:, 1, 1, None] * ny * ny)
    sig_n = np.sqrt(np.maximum(var_n, MIN_SIGMA_M ** 2))
    signed = np.where(inside, dist, -dist)
    p_h = ndtr(signed / sig_n)
    sig_z = np.sqrt(np.maximum(cov[:, 2, 2], MIN_SIGMA_M ** 2))[:, None]
    z = p[:, 2:3]
    p_v = ndtr((g.ceiling_z_m - z) / sig_z) - ndtr((g.floor_z_m - z) / sig_z)
    return np.clip(p_h * p_v, 0.0, 1.0), signed


def ray_inside_fraction(g: ZoneGeometry, origin_enu_m: np.ndarray, dir_enu: np.ndarray) -> np.ndarray:
    """Share of each bearing-only ray's segment inside each zone.

    origin_enu_m, dir_enu : (R, 3) ray origins (m) and unit directions, ENU. The segment runs
    from ``RAY_NEAR_M`` to the zone's ``camera_range_m``. Returns (R, Z) in [0, 1]; 1: all inside.
    """
    o = np.asarray(origin_enu_m, float).reshape(-1, 3)
    d = np.asarray(dir_enu, float).reshape(-1, 3)
    s = np.linspace(0.0, 1.0, RAY_SAMPLES)
    r_m = RAY_NEAR_M + s[None, :] * (g.camera_range_m[:, None] - RAY_NEAR_M)   # (Z, K)
    pts = o[:, None, None, :] + r_m[None, :, :, None] * d[:, None, None, :]     # (R, Z, K, 3)
    inside, _, _ = _edges(g, pts[..., :2])                                      # (R, Z, K, Z')
    zi = np.arange(len(g))
    own = inside[:, zi, :, zi]                                                  # (Z, R, K): zone z's points in z
    z_ok = (pts[..., 2] >= g.floor_z_m[None, :, None]) & (pts[..., 2] <= g.ceiling_z_m[None, :, None])
    return (np.moveaxis(own, 0, 1) & z_ok).mean(-1)


def time_to_entry_s(g: ZoneGeometry, p_enu_m: np.ndarray, v_enu_mps: np.ndarray) -> np.ndarray:
    """(T, Z) seconds until each track's straight-line path enters each zone (inf: never).

    p_enu_m : (T, 3) metres; v_enu_mps : (T, 3) metres per second, ENU.
    """
    p = np.asarray(p_enu_m, float).reshape(-1, 3)
    v = np.asarray(v_enu_mps, float).reshape(-1, 3)
    ab = g.b_m - g.a_m                                        # (Z, E, 2)
    ap = g.a_m[None] - p[:, None, None, :2]                   # (T, Z, E, 2)
    vv = v[:, None, None, :2]
    den = vv[..., 0] * ab[..., 1] - vv[..., 1] * ab[..., 0]   # cross(v, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap[..., 0] * ab[..., 1] - ap[..., 1] * ab[..., 0]) / den
        s = (ap[..., 0] * vv[..., 1] - ap[..., 1] * vv[..., 0]) / den
        z_at = p[:, None, None, 2] + v[:, None, None, 2] * t
    ok = (g.valid & (np.abs(den) > 1e-9) & (t > 0) & (s >= 0) & (s <= 1)
          & (z_at >= g.floor_z_m[:, None]) & (z_at <= g.ceiling_z_m[:, None]))
    return np.where(ok, t, np.inf).min(-1)
