"""Track initiation: group the detections no track took into objects (pure numpy/scipy).

Leftover detections of one window are clustered without chaining different objects
together (a transitive union over every pairwise match would merge neighbours): camera
groups seed clusters, radars join them by 3D Mahalanobis distance, the remaining radar
detections seed their own clusters, single cameras join those by pixel Mahalanobis
distance, and what is left becomes single-ray clusters. See :func:`cluster_detections`.
"""

from __future__ import annotations

import numpy as np

from common.config import FusionSettings
from services.fusion.assignment import gated_assignment
from services.fusion.data_association import (
    RadarCameraMatch,
    associate_radar_camera,
    pair_camera_rays,
)
from services.fusion.observations import CameraObs, RadarObs, SensorSuite

__all__ = ["cluster_detections", "combine_points"]


def combine_points(ps, covs) -> tuple[np.ndarray, np.ndarray]:
    """Information-weighted mean of independent 3D points taken at one instant (exact for a
    position-only linear update, and one Kalman step instead of many)."""
    if len(ps) == 1:
        return np.asarray(ps[0], float), np.asarray(covs[0], float)
    infos = np.linalg.inv(np.asarray(covs, float))
    info = infos.sum(0)
    cov = np.linalg.inv(info)
    p = cov @ np.einsum("nij,nj->i", infos, np.asarray(ps, float))
    return p, 0.5 * (cov + cov.T)



def cluster_detections(cams: list[CameraObs], rads: list[RadarObs], suite: SensorSuite, settings: FusionSettings,
                       params, evidence: dict[str, np.ndarray]) -> tuple[list, list[RadarCameraMatch], int]:
    """Group leftover detections into objects, without chaining different objects.

    1. camera groups (pairing + triangulation, ghosts dropped) are the first seeds;
    2. each radar's detections join the groups by 3D Mahalanobis distance (Hungarian);
    3. the remaining radar detections seed radar clusters, most precise first, each
       taking at most one detection per other radar within the gate of the seed;
    4. the remaining camera detections join radar clusters by Mahalanobis distance in
       pixels (the radar point projected into the camera; Hungarian per camera);
    5. what is left of the cameras becomes single-ray clusters.

    Returns (camera indices, radar indices, seed) with seed = (p_enu_m, cov_enu_m2,
    stamp_ns) of the combined point, or None for a ray-only cluster.
    """
    gate3 = settings.track_gate_chi2
    groups = pair_camera_rays(cams, settings.ray_gate_m, params.max_class_distance,
                              max_speed_mps=params.max_speed_mps, cameras=suite.cameras,
                              evidence=evidence)
    clusters = [[list(g.members), [], g.tri.p_enu_m, g.tri.cov_enu_m2] for g in groups]
    by_radar: dict[str, list[int]] = {}
    for i, r in enumerate(rads):
        by_radar.setdefault(r.sensor_id, []).append(i)
    left_r: list[int] = []
    for idx in by_radar.values():
        if not clusters:
            left_r += idx
            continue
        P = np.array([c[2] for c in clusters])
        C = np.array([c[3] for c in clusters])
        Z = np.array([rads[i].p_enu_m for i in idx])
        R = np.array([rads[i].cov_enu_m2 for i in idx])
        r = Z[None] - P[:, None]
        d2 = np.einsum("gdi,gdi->gd", r, np.linalg.solve(C[:, None] + R[None], r[..., None])[..., 0])
        m, _, um = gated_assignment(d2, gate3)
        for g, d in m:
            clusters[g][1].append(idx[d])
        left_r += [idx[d] for d in um]
    # radar-only clusters, seeded by the most precise detection
    left_r.sort(key=lambda i: float(np.trace(rads[i].cov_enu_m2)))
    radar_clusters: list[list[int]] = []
    taken: set[int] = set()
    for i in left_r:
        if i in taken:
            continue
        taken.add(i)
        members, seen = [i], {rads[i].sensor_id}
        for j in left_r:
            if j in taken or rads[j].sensor_id in seen:
                continue
            r = rads[j].p_enu_m - rads[i].p_enu_m
            if r @ np.linalg.solve(rads[i].cov_enu_m2 + rads[j].cov_enu_m2, r) <= gate3:
                members.append(j)
                seen.add(rads[j].sensor_id)
                taken.add(j)
        radar_clusters.append(members)
    # leftover cameras -> radar clusters (pixel Mahalanobis), else their own ray cluster
    used_c = {i for c in clusters for i in c[0]}
    left_c = [i for i in range(len(cams)) if i not in used_c]
    seeds = [combine_points([rads[j].p_enu_m for j in m], [rads[j].cov_enu_m2 for j in m])
             for m in radar_clusters]
    cam_of: dict[int, list[int]] = {k: [] for k in range(len(radar_clusters))}
    made: list[RadarCameraMatch] = []
    if seeds and left_c:
        pseudo = [RadarObs(rads[m[0]].sensor_id, rads[m[0]].rooftop, rads[m[0]].stamp_ns, p, cov, 0.0, 0.0, 0.0,
                           0.0, None, 0.0) for m, (p, cov) in zip(radar_clusters, seeds)]
        sub = [cams[i] for i in left_c]
        for mt in associate_radar_camera(pseudo, sub, suite.cameras, settings.pixel_gate_chi2,
                                         params.motion_sigma_mps):
            cam_of[mt.radar_index].append(left_c[mt.camera_index])
            made.append(mt)
    used_c |= {i for v in cam_of.values() for i in v}
    out: list[tuple[list[int], list[int], tuple | None]] = []
    for ci, ri, p, cov in clusters:
        stamps = [cams[i].stamp_ns for i in ci] + [rads[j].stamp_ns for j in ri]
        if ri:
            p, cov = combine_points([p] + [rads[j].p_enu_m for j in ri], [cov] + [rads[j].cov_enu_m2 for j in ri])
        out.append((ci, ri, (p, cov, max(stamps))))
    for k, m in enumerate(radar_clusters):
        stamps = [rads[j].stamp_ns for j in m]
        out.append((cam_of[k], m, (seeds[k][0], seeds[k][1], max(stamps))))
    out += [([i], [], None) for i in range(len(cams)) if i not in used_c]
    return out, made, len(groups)
