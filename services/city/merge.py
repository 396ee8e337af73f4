"""The city picture's track merge: every shard's owned tracks into one city-wide list.

Each shard publishes only the tracks in the cells it owns, so in steady state the lists
are disjoint and the merge is a union. Two cases are not, and are fused here:

* the same global id from two shards (for a moment around an ownership change, or a
  target sitting on a border whose two estimates fall on either side): one track;
* two different ids from different shards that are one object by position (3D
  Mahalanobis with both covariances, ``gate_chi2``, at the later of the two tracks' stamps:
  each moved along its velocity), which the shards' own reconcile rule
  has not caught yet: one track, under the id of the track whose shard owns the fused
  position's cell (else the smaller id); counted in ``border_merges``.

Position and covariance of a fused pair are the covariance intersection of the two
(:func:`services.city.handover.covariance_intersection`): the shards share sensors, so
their errors are correlated by an unknown amount. The other fields come from the owner's
copy. Pure; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.messages import FusedTrack
from services.city.handover import covariance_intersection
from services.fusion.tracker import TrackerParams

__all__ = ["MergeStats", "merge_tracks"]

Q_M2PS3 = TrackerParams().q_m2ps3  # the shards' constant-velocity model, to move a track to another list's moment


@dataclass
class MergeStats:
    tracks_in: int = 0
    same_id_fused: int = 0
    border_merges: int = 0


def _pos(t: FusedTrack) -> tuple[np.ndarray, np.ndarray] | None:
    if t.p_enu_m is None or t.cov_enu_m2 is None:
        return None
    return np.asarray(t.p_enu_m, float), np.asarray(t.cov_enu_m2, float).reshape(3, 3)


def _moved(pos: tuple[np.ndarray, np.ndarray], t: FusedTrack, at_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """``pos`` (:func:`_pos` of ``t``) moved along ``t``'s velocity to ``at_ns`` when later than its stamp
    (the covariance grows as the tracker's constant-velocity model's does: ``q dt^3 / 3``)."""
    dt_s = (at_ns - t.stamp_ns) * 1e-9
    if dt_s <= 0 or t.v_enu_mps is None:
        return pos
    return pos[0] + dt_s * np.asarray(t.v_enu_mps, float), pos[1] + (Q_M2PS3 * dt_s**3 / 3.0) * np.eye(3)


def _fuse(a: FusedTrack, b: FusedTrack) -> FusedTrack:
    """``a`` (the owner's copy) with the CI of both positions (``b``'s moved to ``a``'s stamp)."""
    pa, pb = _pos(a), _pos(b)
    if pa is None or pb is None:
        return a if pa is not None or pb is None else b
    pb = _moved(pb, b, a.stamp_ns)
    x, P = covariance_intersection(pa[0], pa[1], pb[0], pb[1])
    return a.model_copy(update={"p_enu_m": x.tolist(), "cov_enu_m2": P.ravel().tolist(),
                                "sensors": sorted(set(a.sensors) | set(b.sensors))[:256]})


def merge_tracks(by_shard: dict[str, list[FusedTrack]], owner_at, gate_chi2: float,
                 floor_m: float = 0.0, members: dict[int, set[int]] | None = None
                 ) -> tuple[list[FusedTrack], MergeStats]:
    """One list from ``{shard: its owned tracks}``.

    ``owner_at(p_enu_m) -> shard id or None``: the owner of the cell holding a point;
    ``floor_m``: 1-sigma added to each position covariance in the gate (as the handover's);
    ``members``, when given, is filled with {output track id: the shard track ids fused into it}.
    Returns (tracks in id order, stats).
    """
    st = MergeStats()
    by_id: dict[int, tuple[str, FusedTrack]] = {}
    fused: dict[int, set[int]] = {}
    for shard, tracks in sorted(by_shard.items()):
        for t in tracks:
            st.tracks_in += 1
            if t.track_id not in by_id:
                by_id[t.track_id] = (shard, t)
                continue
            s0, t0 = by_id[t.track_id]
            st.same_id_fused += 1
            p = _pos(t0) or _pos(t)
            first_is_owner = p is None or owner_at(p[0]) != shard
            by_id[t.track_id] = (s0, _fuse(t0, t)) if first_is_owner else (shard, _fuse(t, t0))
    items = sorted(by_id.values(), key=lambda it: it[1].track_id)
    gone: set[int] = set()
    ranged = [(s, t, _pos(t)) for s, t in items if t.state == "confirmed" and _pos(t) is not None]
    for i, (sa, ta, pa) in enumerate(ranged):
        for sb, tb, pb in ranged[i + 1:]:
            if sa == sb or ta.track_id in gone or tb.track_id in gone:
                continue
            t_ns = max(ta.stamp_ns, tb.stamp_ns)  # the shards' lists are of different moments: compare at one
            (xa, Pa), (xb, Pb) = _moved(pa, ta, t_ns), _moved(pb, tb, t_ns)
            r = xa - xb
            if float(r @ np.linalg.solve(Pa + Pb + (2 * floor_m**2 + 1e-9) * np.eye(3), r)) >= gate_chi2:
                continue
            keep_a = owner_at(pa[0]) == sa or owner_at(pb[0]) != sb
            keep, drop = (ta, tb) if keep_a else (tb, ta)
            by_id[keep.track_id] = (sa if keep_a else sb, _fuse(keep, drop))
            gone.add(drop.track_id)
            fused.setdefault(keep.track_id, {keep.track_id}).update(fused.pop(drop.track_id, {drop.track_id}))
            st.border_merges += 1
    out = [t for _, t in sorted(by_id.values(), key=lambda it: it[1].track_id) if t.track_id not in gone]
    if members is not None:
        members.clear()
        members.update({t.track_id: fused.get(t.track_id, {t.track_id}) for t in out})
    return out, st
