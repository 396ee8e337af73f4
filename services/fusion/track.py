"""One fused 3D track: its Kalman state, lifecycle, class belief and contributions.

The track owns its state (the filter functions in :mod:`services.fusion.kalman` are
stateless); the tracker owns the tracks. Times are capture stamps in ns.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.fusion import kalman
from services.fusion.classification import ClassBelief

__all__ = ["CONFIRMED", "LOST", "TENTATIVE", "Track", "belief_state", "restore_belief"]

TENTATIVE, CONFIRMED, LOST = "tentative", "confirmed", "lost"


@dataclass
class Track:
    """A tracked object in the site ENU frame.

    Attributes
    ----------
    x : (6,) position (m) and velocity (m/s), ENU; P : (6, 6) covariance.
    stamp_ns : capture time the state refers to.
    ranged : True once a 3D measurement (triangulated or radar) has updated it (``range_ns``: the
        newest), False again when rays alone fed it for a while (:meth:`lose_range`); a track
        with only ray updates is a bearing-only track with a large along-ray uncertainty.
    last_ray : (origin_enu_m, dir_enu) of the newest ray update, for bearing-only tracks;
        last_ray_sigma_rad its angular noise.
    sensor_scores : {sensor_id: (M,) class scores} of the newest window it was seen in.
    sensors_seen_ns : {sensor_id: newest capture stamp that contributed}.
    camera_tracks : {camera_id: the camera agent's own track id} for identity continuity.
    last_pair_obs : (camera obs, radar obs) of the newest window with both kinds, from
        which the alert's radar->image pairs (paper Table 1) are computed.
    """

    track_id: int
    x: np.ndarray
    P: np.ndarray
    stamp_ns: int
    first_ns: int
    belief: ClassBelief
    last_update_ns: int = 0
    hits: int = 1
    state: str = TENTATIVE
    ranged: bool = False
    last_ray: tuple[np.ndarray, np.ndarray] | None = None
    last_ray_sigma_rad: float | None = None  # angular 1-sigma of that ray, radians
    ray_only_window: bool = False
    sensor_scores: dict[str, np.ndarray] = field(default_factory=dict)
    sensors_seen_ns: dict[str, int] = field(default_factory=dict)
    camera_tracks: dict[str, int] = field(default_factory=dict)
    newest_measurement_ns: int = 0
    alerted: bool = False
    last_alert_ns: int = 0
    last_alert_label: str = "unknown"
    range_prior_m: float | None = None
    range_ns: int = 0  # capture stamp of the newest 3D update (triangulated or radar point)
    quality: float = 1.0  # smoothed detection ratio over the sensors that should see it
    support_got: float = 0.0       # while tentative: detections by the sensors that should see it,
    support_expected: float = 0.0  # and how many such sensor reports there were
    last_pair_obs: tuple | None = None  # (camera obs, radar obs) of the newest window with both
    zones: tuple[str, ...] = ()          # zones it is inside now (services.fusion.zone_events)
    zone_severity: str = "info"          # highest severity of the zone rules it satisfies now

    @property
    def p_enu_m(self) -> np.ndarray:
        return self.x[:3]

    @property
    def v_enu_mps(self) -> np.ndarray:
        return self.x[3:]

    def predict_to(self, stamp_ns: int, q_m2ps3: float) -> None:
        """Advance the state to ``stamp_ns`` (never backwards)."""
        if stamp_ns > self.stamp_ns:
            self.x, self.P = kalman.predict(self.x, self.P, (stamp_ns - self.stamp_ns) * 1e-9, q_m2ps3)
            self.stamp_ns = stamp_ns

    def predicted(self, stamp_ns: int, q_m2ps3: float) -> tuple[np.ndarray, np.ndarray]:
        """State at ``stamp_ns`` without changing the track."""
        return kalman.predict(self.x, self.P, (stamp_ns - self.stamp_ns) * 1e-9, q_m2ps3)

    def update_point(self, stamp_ns: int, p_enu_m, cov_enu_m2, q_m2ps3: float) -> None:
        self.predict_to(stamp_ns, q_m2ps3)
        self.x, self.P = kalman.update_position(self.x, self.P, np.asarray(p_enu_m, float),
                                                np.asarray(cov_enu_m2, float))
        self.mark_ranged(stamp_ns)
        self._hit(stamp_ns)

    def mark_ranged(self, stamp_ns: int) -> None:
        """A 3D measurement (triangulated or radar point, or a track's seed) placed it at ``stamp_ns``."""
        self.ranged = True
        self.range_ns = max(self.range_ns, stamp_ns)

    def lose_range(self, now_ns: int, range_lost_s: float) -> bool:
        """A ranged track that rays alone have fed for ``range_lost_s`` since its last 3D update
        becomes bearing-only again (True): along the ray nothing has been observed since, so its
        range (held at the present one) and line-of-sight velocity are no longer estimates."""
        if (not self.ranged or self.last_ray is None or self.last_update_ns <= self.range_ns
                or (now_ns - self.range_ns) * 1e-9 < range_lost_s):
            return False
        self.ranged = False
        u = self.x[:3] - self.last_ray[0]
        self.range_prior_m = float(np.linalg.norm(u))
        u = u / max(self.range_prior_m, 1e-9)
        self.x[3:] -= (self.x[3:] @ u) * u
        return True

    def update_ray(self, stamp_ns: int, origin_enu_m, dir_enu, sigma_rad: float, q_m2ps3: float,
                   range_hint_m: float | None = None) -> None:
        """Bearing-only update. A track without range keeps its range prior (blended with
        ``range_hint_m``, e.g. from the box size) and no line-of-sight velocity: along the
        ray nothing is observed, so the estimate must not wander there."""
        self.predict_to(stamp_ns, q_m2ps3)
        o = np.asarray(origin_enu_m, float)
        z, H, R = kalman.ray_measurement(self.x, o, dir_enu, sigma_rad)
        self.x, self.P = kalman.update(self.x, self.P, z, H, R)
        if not self.ranged:
            if range_hint_m is not None:
                self.range_prior_m = (range_hint_m if self.range_prior_m is None
                                      else 0.8 * self.range_prior_m + 0.2 * range_hint_m)
            rel = self.x[:3] - o
            u = rel / max(np.linalg.norm(rel), 1e-9)
            if self.range_prior_m is not None:
                self.x[:3] = o + self.range_prior_m * u
            self.x[3:] -= (self.x[3:] @ u) * u
        self.last_ray = (o, np.asarray(dir_enu, float))
        self.last_ray_sigma_rad = float(sigma_rad)
        self._hit(stamp_ns)

    def _hit(self, stamp_ns: int) -> None:
        self.hits += 1
        self.last_update_ns = max(self.last_update_ns, stamp_ns)

    def position_sigma_m(self) -> float:
        """Largest 1-sigma position uncertainty (m): the along-ray spread of a bearing-only track."""
        return float(np.sqrt(max(np.linalg.eigvalsh(self.P[:3, :3]).max(), 0.0)))

    # -- state export / import (city handover: services.city.handover) ----------------
    def export_state(self) -> dict:
        """The track's state as plain data (msgpack-ready): global id, Kalman mean (6,) and
        covariance (36,) at ``stamp_ns``, lifecycle, class belief, alert state. Sensor
        bookkeeping (per-sensor scores, camera track ids, the last ray) is not exported:
        the next shard sees the target through its own sensors."""
        return {"id": int(self.track_id), "x": self.x.tolist(), "P": self.P.ravel().tolist(),
                "stamp_ns": int(self.stamp_ns), "first_ns": int(self.first_ns),
                "last_update_ns": int(self.last_update_ns), "newest_ns": int(self.newest_measurement_ns),
                "hits": int(self.hits), "state": self.state, "ranged": bool(self.ranged),
                "quality": float(self.quality), "alerted": bool(self.alerted),
                "last_alert_ns": int(self.last_alert_ns), "last_alert_label": self.last_alert_label,
                "belief": belief_state(self.belief)}

    @classmethod
    def from_state(cls, d: dict, belief: ClassBelief) -> Track:
        """A track from :meth:`export_state` output; ``belief`` (fresh, the receiver's
        settings) takes the exported belief. Raises KeyError/ValueError on a malformed state."""
        x = np.asarray(d["x"], float).reshape(6)
        P = np.asarray(d["P"], float).reshape(6, 6)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            raise ValueError("non-finite track state")
        restore_belief(belief, d["belief"])
        tr = cls(int(d["id"]), x, 0.5 * (P + P.T), int(d["stamp_ns"]), int(d["first_ns"]), belief,
                 last_update_ns=int(d["last_update_ns"]), hits=int(d["hits"]), state=str(d["state"]),
                 ranged=bool(d["ranged"]))
        tr.range_ns = tr.stamp_ns if tr.ranged else 0  # not exported: ranged as of the handed-over state
        tr.newest_measurement_ns = int(d["newest_ns"])
        tr.quality = float(d["quality"])
        tr.adopt_alert_state(d)
        return tr

    def adopt_alert_state(self, d: dict) -> None:
        """Take the alert state of an exported track (same object, handed over)."""
        self.alerted = bool(d["alerted"]) or self.alerted
        self.last_alert_ns = max(int(d["last_alert_ns"]), self.last_alert_ns if self.alerted else 0)
        self.last_alert_label = str(d["last_alert_label"])


def _floats(v) -> list | None:
    return None if v is None else np.asarray(v, float).tolist()


def belief_state(b: ClassBelief) -> dict:
    """A :class:`ClassBelief`'s full state (including its label hysteresis) as plain data."""
    return {"belief": _floats(b.belief), "known": np.asarray(b.known, bool).tolist(),
            "scores_ema": _floats(b.scores_ema), "label": b.label, "last_fused": _floats(b.last_fused),
            "t_ns": b._t_ns, "t_ema_ns": list(b._t_ema_ns), "challenger": b._challenger,
            "challenge_since_ns": b._challenge_since_ns}


def restore_belief(b: ClassBelief, d: dict) -> None:
    """Set ``b`` to the state :func:`belief_state` wrote (sizes checked)."""
    n = len(b.belief)
    belief, known, ema = (np.asarray(d[k], float) for k in ("belief", "known", "scores_ema"))
    if belief.shape != (n,) or known.shape != (n,) or ema.shape != (n,) or len(d["t_ema_ns"]) != n:
        raise ValueError("class belief of another class list")
    b.belief, b.known, b.scores_ema = belief, known.astype(bool), ema
    b.label = str(d["label"])
    b.last_fused = None if d["last_fused"] is None else np.asarray(d["last_fused"], float)
    b._t_ns = d["t_ns"]
    b._t_ema_ns = list(d["t_ema_ns"])
    b._challenger = d["challenger"]
    b._challenge_since_ns = d["challenge_since_ns"]
