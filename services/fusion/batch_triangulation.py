"""Many ray groups -> many 3D points in one pass: :func:`common.triangulation.triangulate_rays`
batched over the tracks of a fusion window.

Each track seen from two or more rooftops in a window is triangulated from its rays; with
tens of tracks and tens of cameras that is tens of small least-squares problems, and
their per-call overhead is most of their cost. :func:`triangulate_ray_groups` solves G
groups of up to N rays at once, padded (a mask says which rays are real), with the same
steps as :func:`~common.triangulation.triangulate_rays`: an unweighted first pass, two
passes weighted by ``1 / (range * sigma_rad)^2``, the covariance ``(sum_i w_i P_i)^-1``,
and the same validity rule (well-conditioned normal matrix, every foot of perpendicular
in front of its camera). Tests check it against the single-group function.
:func:`triangulate_tracks` is the tracker's use of it: one group per track, ray origins
moved along the track's velocity to a common stamp. Pure numpy; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.fusion.observations import CameraObs
from services.fusion.track import Track

__all__ = ["RayGroupsTriangulation", "triangulate_ray_groups", "triangulate_tracks"]

MAX_COND = 1e10  # as triangulate_rays: a normal matrix worse than this means (nearly) parallel rays


@dataclass(frozen=True)
class RayGroupsTriangulation:
    """Result of :func:`triangulate_ray_groups` for G groups.

    Attributes
    ----------
    p_enu_m : (G, 3) points, site ENU metres (NaN where invalid for want of a solution).
    cov_enu_m2 : (G, 3, 3) covariances, square metres.
    miss_m : (G,) RMS perpendicular distance from each point to its rays, metres.
    valid : (G,) bool, as ``Triangulation.valid``.
    """

    p_enu_m: np.ndarray
    cov_enu_m2: np.ndarray
    miss_m: np.ndarray
    valid: np.ndarray


def triangulate_ray_groups(origins_enu_m, dirs_enu, sigma_rad, mask, min_range_m: float = 0.1
                           ) -> RayGroupsTriangulation:
    """Least-squares intersection of each of G padded groups of rays.

    Parameters
    ----------
    origins_enu_m : (G, N, 3) ray origins, site ENU metres.
    dirs_enu : (G, N, 3) ray directions (normalised here; padding may be anything non-zero).
    sigma_rad : (G, N) 1-sigma angular noise of each ray, radians.
    mask : (G, N) bool, True for the real rays; every group needs at least two.
    min_range_m : as in ``triangulate_rays``.
    """
    o = np.asarray(origins_enu_m, float)
    m = np.asarray(mask, bool)
    if (m.sum(1) < 2).any():
        raise ValueError("triangulation needs at least two rays per group")
    d = np.where(m[..., None], np.asarray(dirs_enu, float), [1.0, 0.0, 0.0])
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    sig = np.where(m, np.asarray(sigma_rad, float), 1.0)
    projs = (np.eye(3) - d[..., :, None] * d[..., None, :]) * m[..., None, None]     # (G, N, 3, 3)
    proj_o = np.einsum("gnij,gnj->gni", projs, o)                                    # (G, N, 3)
    A = projs.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.linalg.cond(A) <= MAX_COND                                          # NaN cond -> not ok
    eye = np.eye(3)
    p = np.linalg.solve(np.where(ok[:, None, None], A, eye), proj_o.sum(1)[..., None])[..., 0]
    for _ in range(2):
        ranges = np.einsum("gni,gni->gn", p[:, None] - o, d)
        w = np.where(m, 1.0 / (np.maximum(np.abs(ranges), min_range_m) * sig) ** 2, 0.0)
        Aw = np.where(ok[:, None, None], np.einsum("gn,gnij->gij", w, projs), eye)
        p = np.linalg.solve(Aw, np.einsum("gn,gni->gi", w, proj_o)[..., None])[..., 0]
    ranges = np.einsum("gni,gni->gn", p[:, None] - o, d)
    perp = p[:, None] - o - ranges[..., None] * d
    miss = np.sqrt((np.einsum("gni,gni->gn", perp, perp) * m).sum(1) / m.sum(1))
    cov = np.linalg.inv(Aw)
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    valid = ok & ((ranges > min_range_m) | ~m).all(1)
    p = np.where(ok[:, None], p, np.nan)
    cov = np.where(ok[:, None, None], cov, np.inf)
    miss = np.where(ok, miss, np.inf)
    return RayGroupsTriangulation(p, cov, miss, valid)


def triangulate_tracks(work: list[tuple[Track, list[CameraObs]]], max_miss_m: float) -> list[tuple | None]:
    """Triangulate each track's camera detections of one window, all tracks at once.

    Ray origins are shifted by the track's velocity to the newest frame's stamp ``t_g``
    so frames captured apart still meet.

    Parameters
    ----------
    work : (track, its camera detections of the window) items.
    max_miss_m : largest acceptable RMS ray miss distance, metres.

    Returns
    -------
    Per item, ``(t_g_ns, p_enu_m (3,), cov_enu_m2 (3, 3))`` where the cameras span two or
    more rooftops and the triangulation is valid within ``max_miss_m``; else None.
    """
    out: list[tuple | None] = [None] * len(work)
    todo = [k for k, (_, cams) in enumerate(work) if len({c.rooftop for c in cams}) >= 2]
    if not todo:
        return out
    n = max(len(work[k][1]) for k in todo)
    O, D = np.zeros((len(todo), n, 3)), np.zeros((len(todo), n, 3))
    sig, mask = np.ones((len(todo), n)), np.zeros((len(todo), n), bool)
    t_g = []
    for g, k in enumerate(todo):
        tr, cams = work[k]
        t_g.append(max(c.stamp_ns for c in cams))
        dt_s = np.array([c.stamp_ns - t_g[-1] for c in cams], float) * 1e-9
        O[g, :len(cams)] = np.array([c.origin_enu_m for c in cams]) - dt_s[:, None] * tr.x[3:]
        D[g, :len(cams)] = [c.dir_enu for c in cams]
        sig[g, :len(cams)] = [c.sigma_rad for c in cams]
        mask[g, :len(cams)] = True
    tri = triangulate_ray_groups(O, D, sig, mask)
    good = tri.valid & (tri.miss_m <= max_miss_m)
    for g, k in enumerate(todo):
        if good[g]:
            out[k] = (t_g[g], tri.p_enu_m[g], tri.cov_enu_m2[g])
    return out
