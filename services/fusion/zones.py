"""Zone geometry: probability that a track is inside each zone, approach and time to entry.

Zones are prisms in the site ENU frame (:func:`compile_zones` converts the site file's
WGS84 polygons and heights once): a horizontal polygon between ``floor_z_m`` and
``ceiling_z_m`` (ENU ``z``, metres above the site origin). The zones' edges are held
flattened, M of them in all, zone by zone (``edge_start``: each zone's first edge), so one
numpy operation covers tracks x all edges and a per-zone reduction is one ``reduceat``
(a fusion step evaluates ~10 tracks x ~80 edges: the cost is the operation count, not
the arithmetic). Pure numpy/scipy.

**Probability inside** (:func:`inside_probability`), from the track's position mean
``p_enu_m`` (T, 3) and covariance ``cov_enu_m2`` (T, 3, 3): per edge, the distance ``d`` from
the mean to the edge segment over the 1-sigma spread along that direction (``k = d /
sigma``, a Mahalanobis distance along the normal); the horizontal part is ``Phi(+-k)`` of the
zone's edge with the smallest ``k`` (+ inside, - outside): the edge the track is most likely
to be across. Exact for a half-plane; with an isotropic covariance the nearest edge; near a
vertex it overstates an outside point's probability by at most the second edge's share
(zones are tens of metres across, track sigmas metres). The vertical part is
``Phi((ceiling - z) / sigma_z) - Phi((floor - z) / sigma_z)``; the two are multiplied
(horizontal and vertical errors taken as independent).

**Bearing-only tracks** (:func:`ray_inside_fraction`): the share of ``RAY_SAMPLES`` points
along the ray from ``RAY_NEAR_M`` to the zone's ``camera_range_m`` that lie inside; 1 means
the whole segment is inside.

**Approach** (:func:`time_to_entry_s`): the first time ``t > 0`` at which ``p + v t`` crosses
an edge of the polygon with ``z + v_z t`` inside the height band (inf if never).

Fusion calls :func:`inside_terms` (the probability and signed distance) each window, and the
time to entry only for the few (track, zone) pairs where an approach could be announced:
:meth:`ZoneEdges.entry_time_s`, one pair in Python floats, the same operations per edge as
:func:`time_to_entry_s` (bit for bit the same value), after two exact shortcuts to inf (a track
above the ceiling not descending, below the floor not climbing; a path that misses the zone's
bounding circle by more than a metre).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr

from common.config import SiteConfig
from common.zones_config import prism_enu

__all__ = ["RAY_NEAR_M", "RAY_SAMPLES", "ZoneEdges", "ZoneGeometry", "compile_zones", "inside_probability",
           "inside_terms", "ray_inside_fraction", "time_to_entry_s"]

RAY_NEAR_M = 5.0     # a bearing-only ray segment starts this far from the camera, metres
RAY_SAMPLES = 16     # points along it
MIN_SIGMA_M = 0.05   # no track is known better than this (avoids 0 / 0 on a synthetic exact track)
CIRCLE_MARGIN_M = 1.0  # a path must miss a zone's bounding circle by this much to be skipped (rounding: ~1e-10 m)


@dataclass(frozen=True)
class ZoneGeometry:
    """Compiled zones, Z of them, their M edges flattened zone by zone.

    a_m, b_m : (M, 2) edge start and end points, ENU east/north metres; edge_start : (Z,)
    index of each zone's first edge (its edges run to the next zone's first); edge_zone :
    (M,) the zone of each edge. floor_z_m, ceiling_z_m : (Z,) ENU z of the zone's floor and
    ceiling, metres. approach_m, camera_range_m : (Z,) metres. centroid_enu_m : (Z, 2).
    The rest is derived: edge vectors, 1 / length^2, dx / dy (0 for a horizontal edge, which
    never counts as crossed), all (M,).
    """

    names: tuple[str, ...]
    a_m: np.ndarray
    b_m: np.ndarray
    edge_start: np.ndarray
    edge_zone: np.ndarray
    floor_z_m: np.ndarray
    ceiling_z_m: np.ndarray
    approach_m: np.ndarray
    camera_range_m: np.ndarray
    centroid_enu_m: np.ndarray
    polygons_enu_m: tuple[np.ndarray, ...]
    ax: np.ndarray = field(init=False)
    ay: np.ndarray = field(init=False)
    by: np.ndarray = field(init=False)
    ab_x: np.ndarray = field(init=False)
    ab_y: np.ndarray = field(init=False)
    inv_len2: np.ndarray = field(init=False)
    slope_inv: np.ndarray = field(init=False)
    edge_floor_z_m: np.ndarray = field(init=False)
    edge_ceiling_z_m: np.ndarray = field(init=False)
    band_z_m: np.ndarray = field(init=False)

    def __post_init__(self):
        ab = self.b_m - self.a_m
        n2 = np.maximum(ab[:, 0] ** 2 + ab[:, 1] ** 2, 1e-24)
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.where(np.abs(ab[:, 1]) > 0, ab[:, 0] / ab[:, 1], 0.0)
        for name, v in (("ax", self.a_m[:, 0]), ("ay", self.a_m[:, 1]), ("by", self.b_m[:, 1]),
                        ("ab_x", ab[:, 0]), ("ab_y", ab[:, 1]), ("inv_len2", 1.0 / n2), ("slope_inv", slope),
                        ("edge_floor_z_m", self.floor_z_m[self.edge_zone]),
                        ("edge_ceiling_z_m", self.ceiling_z_m[self.edge_zone]),
                        ("band_z_m", np.stack([self.ceiling_z_m, self.floor_z_m]))):
            v = np.ascontiguousarray(v, float)
            object.__setattr__(self, name, v)

    def __len__(self) -> int:
        return len(self.names)


def _centroid(poly: np.ndarray) -> np.ndarray:
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    a = c.sum() / 2
    return np.array([((x + x1) * c).sum() / (6 * a), ((y + y1) * c).sum() / (6 * a)])


class ZoneEdges:
    """One zone's edges and bounding circle as Python floats, for the time to entry of single tracks.

    edges : (ax, ay, ab_x, ab_y) per edge, metres (start, and end less start); floor_z_m,
    ceiling_z_m : ENU z; centre (east, north) and radius_m : a circle holding every vertex.
    """

    __slots__ = ("ceiling_z_m", "centre", "edges", "floor_z_m", "radius_m")

    def __init__(self, g: ZoneGeometry, zi: int):
        lo, hi = int(g.edge_start[zi]), int(g.edge_start[zi + 1]) if zi + 1 < len(g) else len(g.ax)
        self.edges = list(zip(g.ax[lo:hi].tolist(), g.ay[lo:hi].tolist(), g.ab_x[lo:hi].tolist(),
                              g.ab_y[lo:hi].tolist()))
        self.floor_z_m, self.ceiling_z_m = float(g.floor_z_m[zi]), float(g.ceiling_z_m[zi])
        poly = g.polygons_enu_m[zi]
        c = 0.5 * (poly.min(0) + poly.max(0))
        self.centre = (float(c[0]), float(c[1]))
        self.radius_m = float(np.max(np.hypot(poly[:, 0] - c[0], poly[:, 1] - c[1])))

    def entry_time_s(self, px: float, py: float, pz: float, vx: float, vy: float, vz: float) -> float:
        """:func:`time_to_entry_s` of one track (ENU m, m/s) and this zone: bit for bit the same value."""
        floor, ceiling = self.floor_z_m, self.ceiling_z_m
        if (pz > ceiling and vz >= 0.0) or (pz < floor and vz <= 0.0):
            return math.inf  # z + vz t >= z (>= 0 added, rounding is monotonic): never inside the height band
        v2 = vx * vx + vy * vy
        if v2 > 1e-12:  # the path's nearest point to the centre; past the circle and the margin: never
            cx, cy = self.centre
            dx, dy = cx - px, cy - py
            along = max((dx * vx + dy * vy) / v2, 0.0)
            ex, ey = dx - vx * along, dy - vy * along
            reach = self.radius_m + CIRCLE_MARGIN_M + 1e-6 * (abs(px) + abs(py) + abs(cx) + abs(cy))
            if ex * ex + ey * ey > reach * reach:
                return math.inf
        best = math.inf
        for ax, ay, abx, aby in self.edges:  # time_to_entry_s' operations, in its order
            den = vx * aby - vy * abx
            if not abs(den) > 1e-9:
                continue  # parallel: never crossed
            inv = 1.0 / den
            apx, apy = px - ax, py - ay
            t = (apy * abx - apx * aby) * inv
            s = (apy * vx - apx * vy) * inv
            z = vz * t + pz
            if t > 0 and 0 <= s <= 1 and floor <= z <= ceiling and t < best:
                best = t
        return best


def compile_zones(site: SiteConfig) -> ZoneGeometry:
    """The site's ``[[zones]]`` as flattened ENU edge arrays (WGS84 vertices via pymap3d from the origin)."""
    prisms = [prism_enu(z, site.site.origin) for z in site.zones]
    polys = [np.asarray(p, float) for p, _, _ in prisms]
    counts = np.array([len(p) for p in polys], int)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp) if polys else np.zeros(0, np.intp)
    a = np.concatenate(polys) if polys else np.zeros((0, 2))
    b = np.concatenate([np.roll(p, -1, axis=0) for p in polys]) if polys else np.zeros((0, 2))
    return ZoneGeometry(
        names=tuple(z.name for z in site.zones), a_m=a, b_m=b, edge_start=starts,
        edge_zone=np.repeat(np.arange(len(polys)), counts),
        floor_z_m=np.array([f for _, f, _ in prisms], float), ceiling_z_m=np.array([c for _, _, c in prisms], float),
        approach_m=np.array([z.approach_m for z in site.zones], float),
        camera_range_m=np.array([z.camera_range_m for z in site.zones], float),
        centroid_enu_m=np.array([_centroid(p) for p in polys]).reshape(len(polys), 2), polygons_enu_m=tuple(polys))


def _offsets(g: ZoneGeometry, px: np.ndarray, py: np.ndarray):
    """Points (...,) against every edge: (inside (..., Z) bool by even-odd parity, apx, apy (..., M): the
    point less each edge's start, dx, dy (..., M): the point less its closest point on each edge, and
    dx^2, dy^2)."""
    px, py = px[..., None], py[..., None]
    apx, apy = px - g.ax, py - g.ay
    u = apx * g.ab_x
    u += apy * g.ab_y
    u *= g.inv_len2
    np.maximum(u, 0.0, out=u)
    np.minimum(u, 1.0, out=u)                                     # the closest point's share along the edge
    dx, dy = apx - u * g.ab_x, apy - u * g.ab_y
    crosses = (g.ay > py) != (g.by > py)
    crosses &= apx < apy * g.slope_inv
    inside = np.logical_xor.reduceat(crosses, g.edge_start, axis=-1)
    return inside, apx, apy, dx, dy, dx * dx, dy * dy


def inside_terms(g: ZoneGeometry, p: np.ndarray, cov: np.ndarray):
    """:func:`inside_probability` of (T, 3) float means and (T, 3, 3) covariances, unchecked."""
    inside, _, _, dx, dy, dx2, dy2 = _offsets(g, p[:, 0], p[:, 1])         # (T, Z), (T, M) x 6
    kd = np.empty((2, *dx.shape))                                     # k and d^2, for one reduceat
    d2 = np.add(dx2, dy2, out=kd[1])
    # k = d / sigma_n with sigma_n^2 = n' C n, n = (dx, dy) / d: k = d2 / sqrt(q), q = (dx, dy) C (dx, dy)'
    q = cov[:, 0, 0, None] * dx2
    q += cov[:, 1, 1, None] * dy2
    dx *= dy
    dx *= 2.0 * cov[:, 0, 1, None]
    q += dx
    np.maximum(q, (MIN_SIGMA_M ** 2) * d2, out=q)
    q += 1e-300
    np.divide(d2, np.sqrt(q, out=q), out=kd[0])                       # 0 on the edge itself
    k_d = np.minimum.reduceat(kd, g.edge_start, axis=-1)              # (2, T, Z): least k, least d^2 per zone
    np.sqrt(k_d[1], out=k_d[1])
    np.negative(k_d, out=k_d, where=~inside)                          # outside: -k, -distance
    p_h = ndtr(k_d[0])
    sig_z = np.sqrt(np.maximum(cov[:, 2, 2], MIN_SIGMA_M ** 2))[:, None]
    phi = ndtr((g.band_z_m[:, None, :] - p[None, :, 2:3]) / sig_z)    # (2, T, Z): ceiling, floor
    p_h *= phi[0] - phi[1]                                            # horizontal x vertical
    np.maximum(p_h, 0.0, out=p_h)
    np.minimum(p_h, 1.0, out=p_h)
    return p_h, k_d[1]


def inside_probability(g: ZoneGeometry, p_enu_m: np.ndarray, cov_enu_m2: np.ndarray):
    """Probability of each track being inside each zone, and its signed horizontal distance.

    p_enu_m : (T, 3) position means, ENU metres; cov_enu_m2 : (T, 3, 3) covariances, m^2.
    Returns (p_inside (T, Z) in [0, 1], signed_dist_m (T, Z): to the boundary, positive inside).
    """
    p = np.asarray(p_enu_m, float).reshape(-1, 3)
    return inside_terms(g, p, np.asarray(cov_enu_m2, float).reshape(-1, 3, 3))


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
    inside = _offsets(g, pts[..., 0], pts[..., 1])[0]                          # (R, Z, K, Z')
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
    apx, apy = p[:, 0, None] - g.ax, p[:, 1, None] - g.ay                 # (T, M) from the edges' starts
    vx, vy = v[:, 0, None], v[:, 1, None]
    den = vx * g.ab_y - vy * g.ab_x                                        # cross(v, ab)
    inv = 1.0 / np.where(np.abs(den) > 1e-9, den, np.nan)                 # parallel: NaN, never crossed
    t = (apy * g.ab_x - apx * g.ab_y) * inv                                # cross(a - p, ab) / den
    s = (apy * vx - apx * vy) * inv                                        # cross(a - p, v) / den
    z_at = v[:, 2, None] * t
    z_at += p[:, 2, None]
    ok = t > 0
    ok &= s >= 0
    ok &= s <= 1
    ok &= z_at >= g.edge_floor_z_m
    ok &= z_at <= g.edge_ceiling_z_m
    return np.minimum.reduceat(np.where(ok, t, np.inf), g.edge_start, axis=-1)
