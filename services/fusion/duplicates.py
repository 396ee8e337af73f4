"""Which tracks are one object: duplicates to merge, bearing-only and stale tracks another one replaces.

Four rules, each returning indices of tracks to drop (the tracker removes them and
announces them lost):

* :func:`duplicate_tracks` -- two tracks whose positions agree (3D Mahalanobis with both
  covariances, ``track_gate_chi2``) and whose classes agree are one object: the younger
  (or the tentative, or the bearing-only) one goes;
* :func:`superseded_bearings` -- a bearing-only track (one camera's ray, no range) on
  whose ray lies a confirmed ranged track that is being observed (took detections in this
  window): one object, whatever either one's class (a camera alone may call a bird a
  quadrotor where the radar says bird, and class disagreement keeps the two from merging
  and each camera detection on the ray track of its class). Left alone, the ray track
  alerts beside the ranged one and may catch another object crossing the same bearing.
* :func:`camera_orphans` -- two confirmed ranged tracks in one place (the same 3D gate)
  whose classes disagree, where a camera that should see both has fed only one of them,
  this window, while the other has had nothing from it for ``stale_s``: the camera sees
  one object there, and the other track is the stale one (a target gone or swapped whose
  track is kept alive by another object's radar detections);
* :func:`stale_beside_fresh` -- a confirmed track with no detection for a while, beside a
  younger confirmed one that is fed and within reach of where the stale one was last seen:
  the object turned away from the stale track's prediction and the younger took it up.

Pure numpy; no I/O.
"""

from __future__ import annotations

import numpy as np

from services.fusion import kalman
from services.fusion.data_association import class_distance
from services.fusion.track import CONFIRMED, Track

__all__ = ["camera_orphans", "duplicate_tracks", "stale_beside_fresh", "superseded_bearings"]


def _pair_gate(tracks: list[Track], q_m2ps3: float, gate_chi2: float) -> np.ndarray:
    """(T, T) bool: pairs (upper triangle) whose positions agree at the newest track stamp
    (CV prediction with ``q_m2ps3``; 3D Mahalanobis with both covariances within ``gate_chi2``)."""
    t_ref = max(t.stamp_ns for t in tracks)
    X = np.array([t.predicted(t_ref, q_m2ps3)[0][:3] for t in tracks])
    P = np.array([t.P[:3, :3] for t in tracks])
    S = P[:, None] + P[None]
    r = X[:, None] - X[None]
    d2 = np.einsum("abi,abi->ab", r, np.linalg.solve(S + 1e-9 * np.eye(3), r[..., None])[..., 0])
    return np.triu(d2 < gate_chi2, 1)


def duplicate_tracks(tracks: list[Track], q_m2ps3: float, gate_chi2: float, max_class_distance: float) -> set[int]:
    """Indices of the tracks to drop as duplicates of another one.

    Tracks are compared at the newest track stamp (CV prediction with ``q_m2ps3``, m^2/s^3);
    a pair within ``gate_chi2`` (3 dof) whose class beliefs differ by at most
    ``max_class_distance`` (total variation) keeps the one ranking higher by
    (confirmed, ranged, older).
    """
    if len(tracks) < 2:
        return set()
    gone: set[int] = set()
    for a, b in zip(*np.nonzero(_pair_gate(tracks, q_m2ps3, gate_chi2))):
        if a in gone or b in gone:
            continue
        ta, tb = tracks[a], tracks[b]
        if class_distance(ta.belief.signature(), tb.belief.signature()) > max_class_distance:
            continue
        keep_a = (ta.state == CONFIRMED, ta.ranged, -ta.track_id) >= (tb.state == CONFIRMED, tb.ranged, -tb.track_id)
        gone.add(int(b) if keep_a else int(a))
    return gone


def superseded_bearings(tracks: list[Track], fed_by: dict[int, set[str]], reporting_cameras: set[str],
                        gate_chi2: float, motion_sigma_mps: float) -> set[int]:
    """Indices of bearing-only tracks that a confirmed ranged track now accounts for.

    Parameters
    ----------
    tracks : the tracker's tracks.
    fed_by : {track id: the sensors whose detections it took in this window}. Only a
        ranged track in it can replace a ray (one coasting on its prediction explains no
        ray); the bearing-only track itself may be in it or not (a camera that keeps
        calling a bird a quadrotor keeps feeding the ray track of that class while the
        radar and the other cameras feed the ranged bird track).
    reporting_cameras : cameras that reported in this window; a track is only judged when
        one of the cameras that have seen it is among them.
    gate_chi2 : 2-dof gate on the ranged track's offset perpendicular to the ray, against
        its position covariance, the ray's angular noise at that range
        (``last_ray_sigma_rad``) and ``motion_sigma_mps`` (m/s) times the time since the ray.
    """
    ranged = [t for t in tracks if t.ranged and t.state == CONFIRMED and t.track_id in fed_by]
    gone: set[int] = set()
    for k, t in enumerate(tracks):
        if (t.ranged or t.last_ray is None or t.last_ray_sigma_rad is None
                or not reporting_cameras.intersection(t.sensors_seen_ns)):
            continue
        o, u = t.last_ray
        B = kalman.perpendicular_basis(u)
        for r in ranged:
            rel = r.x[:3] - o
            range_m = float(rel @ u)
            if range_m <= 0:
                continue
            dt_s = abs(r.stamp_ns - t.last_update_ns) * 1e-9
            S = B.T @ r.P[:3, :3] @ B + ((range_m * t.last_ray_sigma_rad) ** 2
                                         + (motion_sigma_mps * dt_s) ** 2) * np.eye(2)
            e = B.T @ rel
            if float(e @ np.linalg.solve(S, e)) <= gate_chi2:
                gone.add(k)
                break
    return gone


def camera_orphans(tracks: list[Track], fed_by: dict[int, set[str]], cameras: list[str], sees, now_ns: int,
                   q_m2ps3: float, gate_chi2: float, stale_s: float = 0.5) -> set[int]:
    """Indices of confirmed ranged tracks a camera no longer sees beside one it does see.

    Parameters
    ----------
    tracks : the tracker's tracks.
    fed_by : {track id: the sensors whose detections it took in this window}.
    cameras : the cameras that reported in this window.
    sees : ``sees(cameras, p_enu_m) -> (len(cameras), N) bool`` for (N, 3) ENU points, whether
        each camera should see each point; called only when there is a pair to judge.
    now_ns : the window's reference capture stamp, ns.
    q_m2ps3, gate_chi2 : the 3D gate of :func:`duplicate_tracks`.
    stale_s : how long the dropped track must have had nothing from that camera, seconds
        (one missed frame of a real second object is not enough).
    """
    firm = [k for k, t in enumerate(tracks) if t.state == CONFIRMED and t.ranged]
    fed_cams = {k: [c for c in cameras if c in fed_by.get(tracks[k].track_id, ())] for k in firm}
    fed = [k for k in firm if fed_cams[k]]
    unfed = [k for k in firm if not fed_cams[k]]
    if not fed or not unfed:
        return set()
    sub = [tracks[k] for k in fed + unfed]
    near = _pair_gate(sub, q_m2ps3, gate_chi2)
    if not near[: len(fed), len(fed):].any():
        return set()
    view = dict(zip(cameras, sees(cameras, np.array([t.x[:3] for t in sub]))))
    stale_ns = stale_s * 1e9
    gone: set[int] = set()
    for i, keep in enumerate(fed):
        for j, drop in enumerate(unfed, start=len(fed)):
            if drop in gone or not near[i, j]:
                continue
            seen = tracks[drop].sensors_seen_ns
            if any(view[c][i] and view[c][j] and now_ns - seen.get(c, -(1 << 62)) > stale_ns for c in fed_cams[keep]):
                gone.add(drop)
    return gone


def stale_beside_fresh(tracks: list[Track], fed_by: dict[int, set[str]], now_ns: int, stale_s: float,
                       max_class_distance: float, margin_m: float = 5.0) -> set[int]:
    """Indices of confirmed ranged tracks whose object a younger track has taken up.

    A confirmed ranged track that has had no detection for ``stale_s`` seconds, beside a
    confirmed ranged track that a sensor which has seen the stale one fed in this window
    (``fed_by``), that began after the stale one and at most ``stale_s`` before its last
    update, and that is where the stale one's object could be by now (within the faster
    track's speed times the time since that update, plus three sigmas of both positions
    and ``margin_m``), classes within ``max_class_distance``. The object turned out of the
    stale track's gate (a constant-velocity prediction misses a sharp turn) and the younger
    track took it up; the stale one goes now instead of coasting beside it for the rest of
    ``lose_after_s``.
    """
    fresh = [t for t in tracks if t.state == CONFIRMED and t.ranged and t.track_id in fed_by]
    stale = [k for k, t in enumerate(tracks) if t.state == CONFIRMED and t.ranged and t.track_id not in fed_by
             and (now_ns - t.last_update_ns) * 1e-9 >= stale_s]
    gone: set[int] = set()
    for k in stale:
        s = tracks[k]
        for f in fresh:
            dt_s = (f.stamp_ns - s.stamp_ns) * 1e-9
            if (f.first_ns <= s.first_ns or f.first_ns < s.last_update_ns - stale_s * 1e9 or dt_s <= 0
                    or not fed_by[f.track_id].intersection(s.sensors_seen_ns)):
                continue
            speed = max(float(np.linalg.norm(s.x[3:6])), float(np.linalg.norm(f.x[3:6])))
            reach = speed * dt_s + 3.0 * float(np.sqrt(np.trace(s.P[:3, :3]) + np.trace(f.P[:3, :3]))) + margin_m
            if (float(np.linalg.norm(f.x[:3] - s.x[:3])) <= reach
                    and class_distance(s.belief.signature(), f.belief.signature()) <= max_class_distance):
                gone.add(k)
                break
    return gone
