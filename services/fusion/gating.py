"""Gating and assignment of one window's detections to the tracks (pure numpy/scipy).

Camera detections are gated in pixels (each track projected into each frame's camera,
its covariance through the projection Jacobian), radar detections in 3D; both then go
through one gated Hungarian per sensor frame (:func:`gated_assignment_blocks`), with a
class-disagreement cost supplied by the tracker. Every track, frame and camera is
handled in batched numpy (:class:`~services.fusion.sensor_bank.SensorBank`). No I/O.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from services.fusion import kalman
from services.fusion.assignment import gated_assignment_blocks
from services.fusion.observations import CameraObs, RadarObs
from services.fusion.sensor_bank import SensorBank
from services.fusion.track import Track

__all__ = ["gate_cameras", "gate_radars"]


def gate_cameras(cam_obs: list[CameraObs], tracks: list[Track], Xp, Pp, t_ref_ns: int, bank: SensorBank,
                 class_cost: Callable[[list], np.ndarray], pixel_gate_chi2: float, q_m2ps3: float,
                 camera_track_bonus: float) -> dict[int, list[int]]:
    """Camera detections -> tracks: every track predicted to every frame's stamp and
    projected into its camera at once (:class:`SensorBank`), pixel Mahalanobis gate
    (2 dof, ``pixel_gate_chi2``) with the track's position covariance propagated through
    the projection plus the detection's pixel noise, only for a track that projects in front
    of the camera and near its image (:func:`~services.fusion.sensor_bank.near_image`), then
    one Hungarian per frame. A
    detection that keeps the camera agent's track id for this track costs
    ``camera_track_bonus`` less.

    Parameters
    ----------
    cam_obs : the window's camera detections; tracks : the tracker's tracks (T).
    Xp, Pp : (T, 6), (T, 6, 6) the tracks predicted to ``t_ref_ns`` (CV, ``q_m2ps3``).
    class_cost : detection scores (D,) -> (T, D) class disagreement cost.

    Returns
    -------
    {track index: [detection indices]}.
    """
    out: dict[int, list[int]] = {}
    if not tracks or not cam_obs:
        return out
    q = q_m2ps3
    frames: dict[tuple[str, int], list[int]] = {}
    for i, o in enumerate(cam_obs):
        frames.setdefault((o.sensor_id, o.stamp_ns), []).append(i)
    keys = list(frames)
    rows = np.array([bank.camera_index[c] for c, _ in keys])
    dt = np.array([s - t_ref_ns for _, s in keys], float) * 1e-9                       # (F,)
    p = Xp[None, :, :3] + Xp[None, :, 3:] * dt[:, None, None]                           # (F, T, 3)
    Ppos = Pp[None, :, :3, :3] + (q * np.abs(dt) ** 3 / 3)[:, None, None, None] * np.eye(3)
    uvp, front = bank.project(rows, p)                                              # (F, T, 2)
    J = bank.projection_jacobians(rows, p)                                          # (F, T, 2, 3)
    sigma2 = np.array([cam_obs[idx[0]].sigma_px for idx in frames.values()]) ** 2
    S = J @ Ppos @ J.transpose(0, 1, 3, 2) + sigma2[:, None, None, None] * np.eye(2)    # (F, T, 2, 2)
    order = [i for idx in frames.values() for i in idx]                                  # detections, by frame
    f_of = np.repeat(np.arange(len(keys)), [len(idx) for idx in frames.values()])       # (D,)
    uv = np.array([cam_obs[i].uv_px for i in order])                                     # (D, 2)
    r = uv[:, None] - uvp[f_of]                                                          # (D, T, 2)
    Sd = S[f_of]
    a, b, c = Sd[..., 0, 0], Sd[..., 0, 1], Sd[..., 1, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        d2 = ((c * r[..., 0] ** 2 - 2 * b * r[..., 0] * r[..., 1] + a * r[..., 1] ** 2) / (a * c - b * b)).T
    front &= bank.near_image(rows, uvp)                                                 # a gate that means something
    d2 = np.where(front[f_of].T & np.isfinite(d2), d2, np.inf)                          # (T, D)
    ok = d2 <= pixel_gate_chi2
    if not ok.any():
        return out
    cost = np.where(ok, d2, np.inf) + class_cost([cam_obs[i].scores for i in order])
    det_ids = np.array([-1 if cam_obs[i].camera_track_id is None else cam_obs[i].camera_track_id for i in order])
    keep_ids = np.array([[t.camera_tracks.get(c, -2) for c, _ in keys] for t in tracks])[:, f_of]
    cost = np.where(ok & (det_ids[None] == keep_ids), cost - camera_track_bonus, cost)
    for t, k in gated_assignment_blocks(cost, np.inf, [len(idx) for idx in frames.values()]):
        out.setdefault(t, []).append(order[k])
    return out


def gate_radars(radar_obs: list[RadarObs], Xp, Pp, t_ref_ns: int, class_cost: Callable[[list], np.ndarray],
                track_gate_chi2: float, q_m2ps3: float) -> dict[int, list[int]]:
    """Radar detections -> tracks: 3D Mahalanobis gate (3 dof, ``track_gate_chi2``) with
    the track's predicted position covariance plus the detection's, one Hungarian per
    radar dwell (one detection per track per dwell). Arguments as :func:`gate_cameras`.
    Returns {track index: [detection indices]}."""
    out: dict[int, list[int]] = {}
    if not len(Xp) or not radar_obs:
        return out
    q = q_m2ps3
    frames: dict[tuple[str, int], list[int]] = {}
    for i, o in enumerate(radar_obs):
        frames.setdefault((o.sensor_id, o.stamp_ns), []).append(i)
    order = [i for idx in frames.values() for i in idx]                            # detections, by dwell
    obs = [radar_obs[i] for i in order]
    dt = np.array([o.stamp_ns - t_ref_ns for o in obs], float) * 1e-9                # (D,)
    p = Xp[:, None, :3] + Xp[:, None, 3:] * dt[None, :, None]                       # (T, D, 3)
    S = (Pp[:, None, :3, :3] + (q * np.abs(dt) ** 3 / 3)[None, :, None, None] * np.eye(3)
         + np.array([o.cov_enu_m2 for o in obs])[None])                             # (T, D, 3, 3)
    d2 = kalman.mahalanobis2_3d(np.array([o.p_enu_m for o in obs])[None] - p, S)    # (T, D)
    ok = d2 <= track_gate_chi2
    if not ok.any():
        return out
    cost = np.where(ok, d2, np.inf) + class_cost([o.scores for o in obs])
    for t, k in gated_assignment_blocks(cost, np.inf, [len(idx) for idx in frames.values()]):
        out.setdefault(t, []).append(order[k])
    return out
