"""Track identity across shards: one object, one global id, from the shards' published states.

Every shard publishes the exported state (:meth:`services.fusion.track.Track.export_state`)
of all its confirmed ranged tracks (in its cells, its margin and as far as its sensors
reach) a few times a second. Each shard then applies two rules to what its peers published (:class:`PeerBook`):

* **reconcile** (:meth:`Handover.reconcile`): a local track and a fresh peer track that are
  one object (3D Mahalanobis of the positions, both covariances, within the handover gate)
  carry one id: the id of the copy held by the shard that owns its cell (the only one the
  city picture has shown), else, where both or neither do, the *older* id (``first_ns``,
  then the smaller id). The other side renames its track to that id, takes that track's class belief,
  alert state (``alerted``, last alert time and label) and first time, and fuses the two
  Kalman states by covariance intersection (they share sensors: their errors are
  correlated by an unknown amount, which CI is consistent under). Both shards then hold the
  object under one id; only the cell's owner publishes it and forwards its alerts, so a
  target crossing a border keeps its id and its alert history ("new" once, then updates).
* **take over** (:meth:`Handover.take_over`): when a shard gains cells whose owner is gone,
  each track that owner last published in those cells continues here under its id: a
  local track that is the same object takes that id and state (the city saw the owner's
  id), the others are imported (state, belief, alert state) and go on with this shard's sensors.

Not handed over: zone visits and critical-alert escalation (the engine's zone monitor keys
them by track id, so a renamed or imported track starts its zone visits afresh), per-sensor
scores, camera track ids and the last ray (the next shard sees the target through its own
sensors). A target first confirmed in an overlap may show the non-owner's id for up to one
state period before the rule settles it.

Pure; no I/O. Times are capture stamps in ns.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.fusion import kalman
from services.fusion.track import CONFIRMED, Track

__all__ = ["Handover", "PeerBook", "PeerState", "covariance_intersection"]

OMEGAS = np.linspace(0.0, 1.0, 21)
COARSE_GATE_M = 150.0  # pairs further apart than this (at their own stamps) are never tested


def covariance_intersection(xa, Pa, xb, Pb) -> tuple[np.ndarray, np.ndarray]:
    """Covariance intersection of two estimates of one state with unknown cross-correlation.

    ``P^-1 = w Pa^-1 + (1-w) Pb^-1``, ``x = P (w Pa^-1 xa + (1-w) Pb^-1 xb)``, with ``w``
    in [0, 1] (a 21-point search) minimising ``trace(P)`` (ties: nearest 0.5). Shapes: (n,), (n, n) each.
    """
    Ia, Ib = np.linalg.inv(Pa), np.linalg.inv(Pb)
    best = None
    for w in sorted(OMEGAS, key=lambda w: abs(w - 0.5)):  # ties (equal covariances): the even split
        P = np.linalg.inv(w * Ia + (1 - w) * Ib)
        tr = float(np.trace(P))
        if best is None or tr < best[0] * (1 - 1e-9):
            best = (tr, w, P)
    _, w, P = best
    x = P @ (w * Ia @ xa + (1 - w) * Ib @ xb)
    return x, 0.5 * (P + P.T)


@dataclass
class PeerState:
    """One peer shard's newest state message."""

    shard: str
    stamp_ns: int                 # the peer's wall clock when it published
    cells: set[str]
    tracks: list[dict]            # exported track states
    received_ns: int = 0
    owned: list[int] = field(default_factory=list)   # ids of the tracks in its own cells


@dataclass
class PeerBook:
    """The newest state of every peer shard (the caller drops the ones whose token went)."""

    peers: dict[str, PeerState] = field(default_factory=dict)

    def update(self, st: PeerState) -> bool:
        """Keep ``st`` if it is newer than what is held for that shard; True if kept."""
        old = self.peers.get(st.shard)
        if old is not None and old.stamp_ns >= st.stamp_ns:
            return False
        self.peers[st.shard] = st
        return True

    def owned_ids(self, now_ns: int, max_age_s: float) -> set[int]:
        """Ids the fresh peers hold in their own cells."""
        lim = now_ns - max_age_s * 1e9
        return {i for st in self.peers.values() if st.received_ns >= lim for i in st.owned}

    def fresh(self, now_ns: int, max_age_s: float) -> list[tuple[str, dict]]:
        """(shard, track state) of every peer state received within ``max_age_s``."""
        lim = now_ns - max_age_s * 1e9
        return [(s, t) for s, st in self.peers.items() if st.received_ns >= lim for t in st.tracks]


def _older(a_first_ns: int, a_id: int, b_first_ns: int, b_id: int) -> bool:
    return (a_first_ns, a_id) < (b_first_ns, b_id)


class Handover:
    """Applies the reconcile and take-over rules to one shard's tracker.

    Parameters
    ----------
    tracker : the shard's :class:`services.fusion.tracker.Tracker`.
    gate_chi2 : same-object gate on the 3D position (chi-square, 3 dof).
    q_m2ps3 : the tracker's process noise (to predict peer states to a common time).
    floor_m : 1-sigma added to each side's position covariance in the gate, metres.
    """

    def __init__(self, tracker, gate_chi2: float, q_m2ps3: float, floor_m: float = 0.0):
        self.tracker = tracker
        self.gate_chi2 = gate_chi2
        self.floor_m2 = 2.0 * floor_m ** 2  # added to the sum of the two covariances
        self.q = q_m2ps3
        self.renamed = 0      # local tracks that took an older peer id
        self.imported = 0     # tracks taken over from a gone shard's state
        self.dropped = 0      # second local copies of a track we hold under the peer's id

    def _peer_at(self, d: dict, stamp_ns: int) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(d["x"], float)
        P = np.asarray(d["P"], float).reshape(6, 6)
        dt_s = (stamp_ns - int(d["stamp_ns"])) * 1e-9
        return kalman.predict(x, P, dt_s, self.q) if dt_s > 0 else (x, P)

    def _d2(self, tr: Track, d: dict) -> tuple[float, np.ndarray, np.ndarray]:
        t = max(tr.stamp_ns, int(d["stamp_ns"]))
        xl, Pl = tr.predicted(t, self.q)
        xp, Pp = self._peer_at(d, t)
        r = xl[:3] - xp[:3]
        S = Pl[:3, :3] + Pp[:3, :3] + (self.floor_m2 + 1e-9) * np.eye(3)
        return float(r @ np.linalg.solve(S, r)), xp, Pp

    def _matches(self, peer_tracks: list[dict]) -> list[tuple[float, Track, dict]]:
        """(d2, local, peer) pairs within the gate, one-to-one, nearest first."""
        local = [t for t in self.tracker.tracks if t.ranged]
        cand = []
        if not local or not peer_tracks:
            return []
        XL = np.array([t.x[:3] for t in local])
        XP = np.array([np.asarray(d["x"][:3], float) for d in peer_tracks])
        near = np.linalg.norm(XL[None] - XP[:, None], axis=2) <= COARSE_GATE_M  # (peers, local)
        for k, d in enumerate(peer_tracks):
            for i in np.nonzero(near[k])[0]:
                tr = local[i]
                if tr.track_id == int(d["id"]):
                    continue
                d2, _, _ = self._d2(tr, d)
                if d2 < self.gate_chi2:
                    cand.append((d2, tr, d))
        cand.sort(key=lambda c: c[0])
        used_l, used_p, out = set(), set(), []
        for d2, tr, d in cand:
            if id(tr) in used_l or int(d["id"]) in used_p:
                continue
            used_l.add(id(tr))
            used_p.add(int(d["id"]))
            out.append((d2, tr, d))
        return out

    def reconcile(self, peer_tracks: list[dict], peer_owned: set[int] = frozenset(),
                  local_owned: set[int] = frozenset()) -> list[tuple[int, int]]:
        """Give local copies of a peer's track the peer's id where the rule says so; returns (old id, new id).

        ``peer_owned``: ids the peers hold in their own cells; ``local_owned``: ours. The owner's
        id wins (the city has only ever seen that one); where both or neither own their copy,
        the older id wins (``first_ns``, then the smaller id). Both sides apply the same rule
        to the same pair, so one renames.
        """
        same_id = {int(d["id"]) for d in peer_tracks}
        out = []
        for _, tr, d in self._matches(peer_tracks):
            pid = int(d["id"])
            if self._second_copy(tr, d):
                continue
            p_owns, l_owns = pid in peer_owned, tr.track_id in local_owned
            peer_wins = p_owns if p_owns != l_owns else _older(int(d["first_ns"]), pid, tr.first_ns, tr.track_id)
            if tr.track_id in same_id or not peer_wins:
                continue  # the peer also holds our id, or ours wins: the peer renames
            old_id = tr.track_id
            if self._rename(tr, d):
                out.append((old_id, pid))
        return out

    def _second_copy(self, tr: Track, d: dict) -> bool:
        """If one of ours already carries ``d``'s id and is ``d``'s object too, ``tr`` is a second
        copy of it here (whoever owns it): drop ``tr`` and say so."""
        pid = int(d["id"])
        other = next((t for t in self.tracker.tracks if t.track_id == pid), None)
        if other is None or other is tr or self._d2(other, d)[0] >= self.gate_chi2:
            return False
        self.tracker.drop(tr)
        self.dropped += 1
        return True

    def _rename(self, tr: Track, d: dict) -> bool:
        """``tr`` becomes ``d``'s object under its id (False if that id is in use here)."""
        pid = int(d["id"])
        if self._second_copy(tr, d) or self.tracker.id_in_use(pid):
            return False
        self._absorb(tr, d)
        tr.track_id = pid
        self.renamed += 1
        return True

    def _absorb(self, tr: Track, d: dict) -> None:
        """``tr`` becomes the object ``d`` describes: CI-fused state, its belief, first time, alert state."""
        t = max(tr.stamp_ns, int(d["stamp_ns"]))
        tr.predict_to(t, self.q)
        xp, Pp = self._peer_at(d, t)
        tr.x, tr.P = covariance_intersection(tr.x, tr.P, xp, Pp)
        peer = Track.from_state(d, self.tracker.new_belief())
        tr.belief = peer.belief
        tr.first_ns = min(tr.first_ns, peer.first_ns)
        tr.hits = max(tr.hits, peer.hits)
        if peer.state == CONFIRMED:
            tr.state = CONFIRMED
        tr.adopt_alert_state(d)

    def take_over(self, orphan_tracks: list[dict]) -> list[int]:
        """Continue a gone shard's tracks (those in cells this shard just gained); returns their ids.

        The gone shard owned them, so its ids are the ones the city saw: a local track that
        is the same object takes the orphan's id and state (whatever its age), the others
        are imported. A malformed state raises ValueError/KeyError (the caller counts it).
        """
        out = []
        for _, tr, d in self._matches(orphan_tracks):
            if self._rename(tr, d):
                out.append(int(d["id"]))
        for d in orphan_tracks:
            pid = int(d["id"])
            if pid in out or self.tracker.id_in_use(pid):
                continue
            self.tracker.adopt(Track.from_state(d, self.tracker.new_belief()))
            out.append(pid)
            self.imported += 1
        return out
