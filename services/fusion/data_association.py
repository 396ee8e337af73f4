"""Data-level fusion: which detections from different sensors are one object.

* **camera <-> camera** (paper eq. 5-6 and the two-ray intersection): rays from cameras on
  different rooftops are gated on their miss distance (closest approach of the two lines)
  and on the consistency of their class scores, paired by Hungarian per camera pair, and
  merged into N-view groups that are triangulated by least squares
  (:func:`common.triangulation.triangulate_rays`).
* **radar <-> camera** (paper section 3.1.3): each radar position is projected into every
  camera that should see it (:meth:`PinholeCamera.project`, the one camera model) and
  compared with the camera's detections by Mahalanobis distance in pixels, with the radar
  covariance propagated through :meth:`PinholeCamera.projection_jacobian` plus the
  detection's pixel noise; Hungarian with a chi-square gate. Each match reports the
  detection pixel and the projected ("transformed") pixel: the paper's Table 1.

Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.camera_model import PinholeCamera
from common.messages import CLASSES
from common.triangulation import Triangulation, triangulate_rays
from services.fusion.assignment import gated_assignment
from services.fusion.observations import CameraObs, RadarObs
from services.fusion.sensor_bank import SensorBank, near_image

__all__ = [
    "RadarCameraMatch",
    "RayGroup",
    "associate_radar_camera",
    "class_distance",
    "image_pairs",
    "pair_camera_rays",
    "pixel_mahalanobis",
    "ray_miss_matrix",
]


@dataclass
class RayGroup:
    """Camera detections (indices into the input list) seen as one object, triangulated."""

    members: list[int]
    tri: Triangulation


@dataclass
class RadarCameraMatch:
    """One radar detection confirmed by one camera detection.

    ``uv_det_px`` is the paper's "coordinate in the image", ``uv_proj_px`` its
    "transformed coordinate" (the radar position projected into the camera);
    ``offset_px = uv_det_px - uv_proj_px``; ``d2`` the pixel Mahalanobis distance squared.
    """

    radar_index: int
    camera_index: int
    camera_id: str
    radar_id: str
    uv_det_px: np.ndarray
    uv_proj_px: np.ndarray
    d2: float

    @property
    def offset_px(self) -> np.ndarray:
        return self.uv_det_px - self.uv_proj_px


def class_distance(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Total-variation distance between two class-score vectors, in [0, 1], over the classes
    both score (NaN: not scored), each renormalised over those.

    A sensor that reported no class is consistent with anything (distance 0).
    """
    if a is None or b is None:
        return 0.0
    both = ~(np.isnan(a) | np.isnan(b))
    if not both.all():
        a, b = a[both], b[both]
    sa, sb = a.sum(), b.sum()
    if sa <= 0 or sb <= 0:
        return 0.0
    return float(0.5 * np.abs(a / sa - b / sb).sum())


_NO_CLASS = np.zeros(len(CLASSES))


def normalised_scores(scores: list) -> tuple[np.ndarray, np.ndarray]:
    """Rows of class scores scaled to sum 1 over the classes each scores, (N, M) (NaN: not
    scored), and (N,) "has a class" flags."""
    M = np.array([_NO_CLASS if v is None else v for v in scores], float).reshape(len(scores), len(CLASSES))
    tot = np.where(np.isnan(M), 0.0, M).sum(1)
    has = tot > 0
    return M / np.where(has, tot, 1.0)[:, None], has


def class_distance_matrix(a, b) -> np.ndarray:
    """:func:`class_distance` for every pair, (len(a), len(b)); ``a``/``b`` are lists of
    score vectors (or None) or the output of :func:`normalised_scores`."""
    A, ha = a if isinstance(a, tuple) else normalised_scores(a)
    B, hb = b if isinstance(b, tuple) else normalised_scores(b)
    ma, mb = np.isnan(A), np.isnan(B)
    if ma.any() or mb.any():
        pattern = np.concatenate([ma[ha], mb[hb]])
        if len(pattern) and not (pattern == pattern[0]).all():
            return _per_pair_distance(A, ha, ma, B, hb, mb)
        A, B = np.where(ma, 0.0, A), np.where(mb, 0.0, B)  # one class set throughout: compare on it
    D = 0.5 * np.abs(A[:, None] - B[None]).sum(-1)
    return np.where(ha[:, None] & hb[None], D, 0.0)


def _per_pair_distance(A, ha, ma, B, hb, mb) -> np.ndarray:
    """Class distances over the classes both rows of each pair score, renormalised over those."""
    both = ~ma[:, None] & ~mb[None]
    Az = np.where(both, np.where(ma, 0.0, A)[:, None], 0.0)
    Bz = np.where(both, np.where(mb, 0.0, B)[None], 0.0)
    sa, sb = Az.sum(-1), Bz.sum(-1)
    ok = (sa > 0) & (sb > 0) & ha[:, None] & hb[None]
    D = 0.5 * np.abs(Az / np.where(ok, sa, 1.0)[..., None] - Bz / np.where(ok, sb, 1.0)[..., None]).sum(-1)
    return np.where(ok, D, 0.0)


def ray_miss_matrix(o_a, D_a, o_b, D_b, min_range_m: float = 0.5) -> np.ndarray:
    """Closest-approach distance between every ray of camera a and every ray of camera b.

    Parameters
    ----------
    o_a, o_b : (3,) ray origins, site ENU metres; D_a (Na, 3), D_b (Nb, 3) unit directions.

    Returns
    -------
    (Na, Nb) miss distances in metres; inf where the rays are parallel or meet behind a camera.
    """
    w0 = np.asarray(o_a, float) - np.asarray(o_b, float)
    b = D_a @ D_b.T
    d = D_a @ w0
    e = D_b @ w0
    den = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (b * e[None, :] - d[:, None]) / den
        t2 = (e[None, :] - b * d[:, None]) / den
    p1 = o_a + t1[..., None] * D_a[:, None, :]
    p2 = o_b + t2[..., None] * D_b[None, :, :]
    miss = np.linalg.norm(p1 - p2, axis=-1)
    bad = (den < 1e-9) | ~(t1 > min_range_m) | ~(t2 > min_range_m)
    return np.where(bad, np.inf, miss)


def _triangulate_group(obs: list[CameraObs], members: list[int], gate_m: float) -> RayGroup | None:
    """Triangulate; drop the worst ray while any ray misses the point by more than ``gate_m``."""
    members = list(members)
    while len(members) >= 2 and len({obs[i].rooftop for i in members}) >= 2:
        tri = triangulate_rays([obs[i].origin_enu_m for i in members], [obs[i].dir_enu for i in members],
                               [obs[i].sigma_rad for i in members])
        if not tri.valid:
            return None
        rel = tri.p_enu_m - np.array([obs[i].origin_enu_m for i in members])
        D = np.array([obs[i].dir_enu for i in members])
        dist = np.linalg.norm(rel - np.einsum("ni,ni->n", rel, D)[:, None] * D, axis=1)
        worst = int(np.argmax(dist))
        if dist[worst] <= gate_m:
            return RayGroup(members, tri)
        members.pop(worst)
    return None


def _unsupported(group: RayGroup, obs: list[CameraObs], evidence: dict[str, np.ndarray],
                 cameras: dict[str, PinholeCamera], gate_m: float) -> int:
    """Cameras that reported this window and see the point, yet detected nothing near it."""
    p = group.tri.p_enu_m[None]
    members = {obs[i].sensor_id for i in group.members}
    misses = 0
    for cam_id, uv in evidence.items():
        if cam_id in members:
            continue
        cam = cameras[cam_id]
        if not cam.in_view(p, margin_px=10.0)[0]:
            continue
        uvp, _ = cam.project(p)
        rng_m = float(np.linalg.norm(group.tri.p_enu_m - cam.position_enu_m))
        tol_px = max(10.0, cam.focal_px * gate_m / max(rng_m, 1.0))
        if len(uv) == 0 or np.min(np.linalg.norm(uv - uvp[0], axis=1)) > tol_px:
            misses += 1
    return misses


def pair_camera_rays(obs: list[CameraObs], gate_m: float, max_class_distance: float = 0.8,
                     class_weight: float = 1.0, max_speed_mps: float = 20.0,
                     cameras: dict[str, PinholeCamera] | None = None,
                     evidence: dict[str, np.ndarray] | None = None) -> list[RayGroup]:
    """Pair and group camera detections from different rooftops; triangulate each group.

    Parameters
    ----------
    obs : camera detections of one window (any cameras).
    gate_m : largest acceptable miss distance between two rays (``ray_gate_m``), metres; it
        grows by ``max_speed_mps * |dt|`` for frames captured ``dt`` apart.
    max_class_distance : pairs whose class scores differ more (total variation) are refused.
    cameras, evidence : optional ghost test. ``evidence`` maps each camera that reported
        in this window to its (K, 2) detection centres (all of them, tracked or not). A
        group is dropped when more cameras see its point without a detection near it
        than there are rays in the group: with many cameras, two rays of different
        objects often cross (a "ghost"), but then the other cameras see nothing there.

    Returns
    -------
    Groups of two or more detections from at least two rooftops whose triangulated point
    lies within ``gate_m`` of every member ray (outlying rays are dropped first).
    """
    by_cam: dict[str, list[int]] = {}
    for i, o in enumerate(obs):
        by_cam.setdefault(o.sensor_id, []).append(i)
    cams = sorted(by_cam)
    edges: list[tuple[float, int, int]] = []
    for ia, ca in enumerate(cams):
        for cb in cams[ia + 1:]:
            A, B = by_cam[ca], by_cam[cb]
            if obs[A[0]].rooftop == obs[B[0]].rooftop:
                continue  # no baseline to triangulate on
            Da = np.array([obs[i].dir_enu for i in A])
            Db = np.array([obs[i].dir_enu for i in B])
            miss = ray_miss_matrix(obs[A[0]].origin_enu_m, Da, obs[B[0]].origin_enu_m, Db)
            dt = np.abs(np.array([obs[i].stamp_ns for i in A])[:, None]
                        - np.array([obs[j].stamp_ns for j in B])[None, :]) * 1e-9
            gate = gate_m + max_speed_mps * dt
            cls = class_distance_matrix([obs[i].scores for i in A], [obs[j].scores for j in B])
            cost = (miss / gate) ** 2 + class_weight * cls
            cost[(miss > gate) | (cls > max_class_distance)] = np.inf
            matches, _, _ = gated_assignment(cost, np.inf)
            edges.extend((float(cost[r, c]), A[r], B[c]) for r, c in matches)
    # Kruskal-style grouping: cheapest links first, never two detections of one camera together
    parent = list(range(len(obs)))
    cams_of = {i: {obs[i].sensor_id} for i in range(len(obs))}

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for _, i, j in sorted(edges):
        ri, rj = find(i), find(j)
        if ri == rj or cams_of[ri] & cams_of[rj]:
            continue
        parent[rj] = ri
        cams_of[ri] |= cams_of.pop(rj)
    groups: dict[int, list[int]] = {}
    for i in range(len(obs)):
        groups.setdefault(find(i), []).append(i)
    out = []
    for members in groups.values():
        if len(members) < 2:
            continue
        g = _triangulate_group(obs, members, gate_m)
        if g is None:
            continue
        if cameras is not None and evidence is not None and _unsupported(g, obs, evidence, cameras,
                                                                          gate_m) > len(g.members):
            continue
        out.append(g)
    return out


def pixel_mahalanobis(camera: PinholeCamera, p_enu_m, cov_enu_m2, uv_px, sigma_px: float):
    """Project a 3D point with covariance into a camera and compare it with detections.

    Parameters
    ----------
    p_enu_m : (3,) point; cov_enu_m2 : (3, 3) its covariance, site ENU.
    uv_px : (N, 2) detection centres; sigma_px : detection centre noise, pixels.

    Returns
    -------
    uv_proj_px : (2,) projected point (NaN if behind the camera).
    d2 : (N,) squared Mahalanobis distances in pixels (inf if behind the camera or far outside its image:
        :func:`~services.fusion.sensor_bank.near_image`).
    S : (2, 2) innovation covariance, pixels^2.
    """
    uv_proj, front = camera.project(np.asarray(p_enu_m, float).reshape(1, 3))
    uv_det = np.atleast_2d(np.asarray(uv_px, float))
    if not (front[0] and near_image(uv_proj[0], camera.image_size_px)):
        return uv_proj[0], np.full(len(uv_det), np.inf), np.full((2, 2), np.inf)
    J = camera.projection_jacobian(p_enu_m)
    S = J @ cov_enu_m2 @ J.T + sigma_px**2 * np.eye(2)
    r = uv_det - uv_proj[0]
    d2 = np.einsum("ni,ij,nj->n", r, np.linalg.inv(S), r)
    return uv_proj[0], d2, S


def associate_radar_camera(radar_obs: list[RadarObs], camera_obs: list[CameraObs],
                           cameras: dict[str, PinholeCamera], gate_chi2: float,
                           motion_sigma_mps: float = 10.0) -> list[RadarCameraMatch]:
    """Match radar detections to camera detections camera by camera (Hungarian per pair).

    The radar covariance is inflated by ``(motion_sigma_mps * |dt|)^2`` for a frame captured
    ``dt`` away from the dwell, since the object moved in between.
    """
    out: list[RadarCameraMatch] = []
    if not radar_obs or not camera_obs:
        return out
    by_cam: dict[str, list[int]] = {}
    for i, o in enumerate(camera_obs):
        by_cam.setdefault(o.sensor_id, []).append(i)
    by_radar: dict[str, list[int]] = {}
    for i, o in enumerate(radar_obs):
        by_radar.setdefault(o.sensor_id, []).append(i)
    for cam_id, idx in by_cam.items():
        cam = cameras[cam_id]
        uv = np.array([camera_obs[i].uv_px for i in idx])
        sigma_px = camera_obs[idx[0]].sigma_px
        for radar_id, ridx in by_radar.items():
            cost = np.full((len(ridx), len(idx)), np.inf)
            proj = {}
            for a, ri in enumerate(ridx):
                ro = radar_obs[ri]
                dt = abs(ro.stamp_ns - camera_obs[idx[0]].stamp_ns) * 1e-9
                cov = ro.cov_enu_m2 + (motion_sigma_mps * dt) ** 2 * np.eye(3)
                uvp, d2, _ = pixel_mahalanobis(cam, ro.p_enu_m, cov, uv, sigma_px)
                cost[a] = d2
                proj[a] = uvp
            matches, _, _ = gated_assignment(cost, gate_chi2)
            for a, c in matches:
                out.append(RadarCameraMatch(ridx[a], idx[c], cam_id, radar_id, uv[c].copy(), proj[a],
                                            float(cost[a, c])))
    return out


def image_pairs(cams: list[CameraObs], rads: list[RadarObs], bank: SensorBank
                ) -> dict[str, tuple[np.ndarray, np.ndarray, str]]:
    """Per camera: (its detection pixel, the object's radar position projected into it, radar
    id) -- the paper's Table 1 "coordinate in the image" vs "transformed coordinate". A radar
    on the camera's own rooftop is preferred (the paper's side-by-side set-up), else the most
    precise radar detection (ties: the first). All cameras are projected in one
    :meth:`SensorBank.project` call."""
    out: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}
    if not cams or not rads:
        return out
    trace = [float(np.trace(r.cov_enu_m2)) for r in rads]
    best = int(np.argmin(trace))
    best_on_roof: dict[str, int] = {}
    for k, r in enumerate(rads):
        j = best_on_roof.get(r.rooftop)
        if j is None or trace[k] < trace[j]:
            best_on_roof[r.rooftop] = k
    first: dict[str, CameraObs] = {}
    for c in cams:
        first.setdefault(c.sensor_id, c)
    chosen = [(c, rads[best_on_roof.get(c.rooftop, best)]) for c in first.values()]
    uvp, front = bank.project([bank.camera_index[c.sensor_id] for c, _ in chosen],
                              np.array([r.p_enu_m for _, r in chosen])[:, None])
    for k, (c, r) in enumerate(chosen):
        if front[k, 0]:
            out[c.sensor_id] = (c.uv_px.copy(), uvp[k, 0], r.sensor_id)
    return out
