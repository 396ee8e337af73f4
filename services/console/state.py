"""What the browsers are shown: live tracks with trails, recent alerts, sensor health (pure; no I/O).

Fed with decoded wire messages (:class:`common.messages.TrackList`, :class:`Alert`, or their
fast views) and the fusion status; produces the JSON-ready dicts the page draws. Tracks are
keyed by ``track_id``; a track leaves the live picture as *lost* (the page fades it) when a
``lost`` alert names it, when a track list says ``lost``, or when a track list no longer
holds it; it is forgotten ``fade_s`` later. Trails keep the last ``trail_s`` seconds of
positions (site ENU metres). Times: ``*_ns`` are wall-clock nanoseconds since the epoch.
A track's detail carries the camera crop that shows it (:mod:`services.console.crops`).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

__all__ = ["ConsoleState", "alert_json", "track_json"]

V3_FIELDS = ("severity", "zones", "zone", "zone_rule", "p_inside", "possible", "eta_s", "allowed", "lat_deg",
             "lon_deg", "alt_m", "ref_name", "ref_range_m", "ref_bearing_deg", "about_alert_id", "ack_by", "ack_note",
             "renotify")
TRAIL_MAX_POINTS = 600  # 60 s at 10 Hz
BELIEF_HISTORY = 120     # belief samples kept per track (one a second: two minutes)


def _r(x: float, nd: int = 2) -> float:
    return round(float(x), nd)


def _cov_en(cov) -> list[float] | None:
    """Row-major 3x3 ENU covariance -> [var_e, cov_en, var_n] (m^2), the map's ellipse."""
    if cov is None:
        return None
    return [_r(cov[0], 3), _r(cov[1], 3), _r(cov[4], 3)]


def track_json(t) -> dict:
    """A :class:`FusedTrack` (or view) as the page's track record."""
    p = t.p_enu_m
    belief = dict(t.belief or {})
    conf = belief.get(t.label, max(belief.values(), default=0.0)) if belief else \
        float((t.class_scores or {}).get(t.label, 0.0))
    d = {"id": int(t.track_id), "label": t.label, "conf": _r(conf, 3), "state": t.state,
         "t_ns": int(t.stamp_ns), "sensors": list(t.sensors),
         "p": None if p is None else [_r(p[0]), _r(p[1]), _r(p[2])],
         "v": None if t.v_enu_mps is None else [_r(x) for x in t.v_enu_mps],
         "cov": _cov_en(t.cov_enu_m2),
         "scores": {k: _r(v, 3) for k, v in (t.class_scores or {}).items()},
         "belief": {k: _r(v, 3) for k, v in belief.items()}}
    if p is None and t.ray_origin_enu_m is not None:
        d["ray"] = [[_r(x) for x in t.ray_origin_enu_m], [_r(x, 4) for x in t.ray_dir_enu]]
    return d


def alert_json(a) -> dict:
    """An :class:`Alert` (or view) as the page's alert record (every field the list and detail use)."""
    p = a.p_enu_m
    d = {"alert_id": int(a.alert_id), "track_id": int(a.track_id), "event": a.event, "label": a.label,
         "confidence": _r(a.confidence, 3), "stamp_ns": int(a.stamp_ns), "published_ns": int(a.published_ns),
         "p": None if p is None else [_r(p[0]), _r(p[1]), _r(p[2])],
         "v": None if a.v_enu_mps is None else [_r(x) for x in a.v_enu_mps], "cov": _cov_en(a.cov_enu_m2),
         "sensors": list(a.sensors), "degraded": list(a.degraded),
         "scores": {k: _r(v, 3) for k, v in (a.class_scores or {}).items()},
         "sensor_scores": {s: {k: _r(v, 3) for k, v in sc.items()} for s, sc in (a.sensor_scores or {}).items()},
         "belief": {k: _r(v, 3) for k, v in (a.belief or {}).items()}}
    for name in V3_FIELDS:  # version 3: zones, severity, where, acknowledgement (None/empty in v1/v2 alerts)
        v = getattr(a, name, None)
        if v is not None and v != [] and v is not False:
            d[name] = list(v) if name == "zones" else v
    return d


@dataclass
class _Live:
    rec: dict
    trail: deque = field(default_factory=lambda: deque(maxlen=TRAIL_MAX_POINTS))  # (t_ns, e, n)
    belief: deque = field(default_factory=lambda: deque(maxlen=BELIEF_HISTORY))  # (t_ns, {class: p})
    lost_ns: int | None = None
    seen_ns: int = 0  # wall time of the last message about it


TRACK_EVENTS = ("new", "update")  # the alert events that say a track is alive; "lost" ends it; the
# others (zone events, ack, escalate) carry its geometry but do not change its life cycle


class ConsoleState:
    """Live picture of one site, updated from the bus, read by the WebSocket hub."""

    def __init__(self, trail_s: float = 30.0, fade_s: float = 10.0, max_alerts: int = 500, silent_s: float = 5.0,
                 crops=None):
        self.crops = crops  # a services.console.crops.CropStore, or None (no camera crops)
        self.trail_ns = int(trail_s * 1e9)
        self.silent_ns = int(silent_s * 1e9)  # a live track nothing has mentioned for this long is lost
        self.fade_ns = int(fade_s * 1e9)
        self.tracks: dict[int, _Live] = {}
        self.alerts: deque[dict] = deque(maxlen=max_alerts)
        self.acks: dict[int, dict] = {}
        self.health: dict = {"fusion_alive": None, "router_connected": None, "sensors": {}, "status_age_s": None}
        self.counts = {"track_lists": 0, "alerts": 0}

    # -- updates ------------------------------------------------------------------------
    def _touch(self, rec: dict, now_ns: int) -> _Live:
        live = self.tracks.get(rec["id"])
        if live is None:
            live = self.tracks[rec["id"]] = _Live(rec)
        elif rec.get("t_ns", 0) < live.rec.get("t_ns", 0):
            # older than what the map shows (an ack alert carries the acknowledged alert's place and
            # time; an alert may be queued behind a newer track list): it moves and relabels nothing
            live.seen_ns = now_ns
            if "state" in rec:
                live.rec["state"] = rec["state"]
            return live
        else:
            live.rec.update(rec)
        live.seen_ns = now_ns
        if rec.get("p") is not None:
            tr = live.trail
            if not tr or rec["t_ns"] > tr[-1][0]:
                tr.append((rec["t_ns"], rec["p"][0], rec["p"][1]))
            while tr and tr[0][0] < rec["t_ns"] - self.trail_ns:
                tr.popleft()
        if rec.get("belief") and (not live.belief or rec["t_ns"] - live.belief[-1][0] >= 1e9):
            live.belief.append((rec["t_ns"], rec["belief"]))
        return live

    def _lose(self, live: _Live, now_ns: int) -> None:
        if live.lost_ns is None:
            live.lost_ns = now_ns
        live.rec["state"] = "lost"

    def on_tracks(self, msg, now_ns: int) -> list[dict]:
        """A track list: returns the records of the confirmed and newly lost tracks (the page's update)."""
        self.counts["track_lists"] += 1
        seen, out = set(), []
        for t in msg.tracks:
            if t.state == "tentative" and t.track_id not in self.tracks:
                continue
            rec = track_json(t)
            seen.add(rec["id"])
            live = self._touch(rec, now_ns)
            if t.state == "lost":
                self._lose(live, now_ns)
            else:
                live.lost_ns = None
            out.append(live.rec)
        for tid, live in self.tracks.items():
            if tid not in seen and live.lost_ns is None:
                self._lose(live, now_ns)
                out.append(live.rec)
        return out

    def on_alert(self, a, now_ns: int) -> tuple[dict, dict | None]:
        """An alert: (its record for the list, the track record it updates, or None)."""
        self.counts["alerts"] += 1
        rec = alert_json(a)
        rec.update(self.acks.get(rec["alert_id"], {}))
        if a.event == "ack" and rec.get("about_alert_id") is not None:  # fusion stored an acknowledgement
            self.on_ack(rec["about_alert_id"], {"by": rec.get("ack_by"), "note": rec.get("ack_note"),
                                                "ack_ns": rec["published_ns"], "alert_id": rec["about_alert_id"]})
        self.alerts.append(rec)
        trk = {"id": rec["track_id"], "label": rec["label"], "conf": rec["confidence"], "t_ns": rec["stamp_ns"],
               "sensors": rec["sensors"], "p": rec["p"], "v": rec["v"], "cov": rec["cov"], "scores": rec["scores"],
               "belief": rec["belief"], "state": "lost" if a.event == "lost" else "confirmed"}
        if a.p_enu_m is None and a.ray_origin_enu_m is not None:
            trk["ray"] = [list(a.ray_origin_enu_m), list(a.ray_dir_enu)]
        known = self.tracks.get(trk["id"])
        if a.event not in TRACK_EVENTS and a.event != "lost" and (known is None or known.lost_ns is not None):
            return rec, None  # a zone event or ack about a track gone from the map does not bring it back
        if a.event not in TRACK_EVENTS:
            trk.pop("state")
        live = self._touch(trk, now_ns)
        if a.event == "lost":
            self._lose(live, now_ns)
        elif a.event in TRACK_EVENTS:
            live.lost_ns = None
        return rec, live.rec

    def on_ack(self, alert_id: int, ack: dict) -> None:
        if len(self.acks) >= 10 * (self.alerts.maxlen or 500):
            self.acks.pop(next(iter(self.acks)))
        self.acks[alert_id] = {"acknowledged": ack}
        for rec in self.alerts:
            if rec["alert_id"] == alert_id:
                rec["acknowledged"] = ack

    def expire(self, now_ns: int) -> tuple[list[dict], list[int]]:
        """Lose tracks silent for ``silent_s`` (fusion publishes no empty track list), forget tracks
        lost more than ``fade_s`` ago; returns (the records just lost, the forgotten ids)."""
        lost = []
        for live in self.tracks.values():
            if live.lost_ns is None and now_ns - live.seen_ns > self.silent_ns:
                self._lose(live, now_ns)
                lost.append(live.rec)
        gone = [tid for tid, live in self.tracks.items()
                if live.lost_ns is not None and now_ns - live.lost_ns > self.fade_ns]
        for tid in gone:
            del self.tracks[tid]
        if self.crops is not None:
            self.crops.expire(now_ns)
        return lost, gone

    # -- reads ----------------------------------------------------------------------------
    def snapshot(self, now_ns: int) -> dict:
        """Everything a newly connected page needs: tracks with trails, the alert list, health."""
        tracks = []
        for live in self.tracks.values():
            rec = dict(live.rec)
            rec["trail"] = [[t, _r(e), _r(n)] for t, e, n in live.trail]
            rec["lost_age_s"] = None if live.lost_ns is None else _r((now_ns - live.lost_ns) / 1e9)
            tracks.append(rec)
        return {"type": "snapshot", "now_ns": now_ns, "tracks": tracks, "alerts": list(self.alerts),
                "health": self.health}

    def track_detail(self, track_id: int, now_ns: int | None = None) -> dict | None:
        """One track with its belief over time, the alerts that name it (newest first) and its crop."""
        live = self.tracks.get(track_id)
        alerts = [a for a in reversed(self.alerts) if a["track_id"] == track_id]
        if live is None and not alerts:
            return None
        return {"track": None if live is None else live.rec,
                "belief_history": [] if live is None else [[t, b] for t, b in live.belief],
                "alerts": alerts[:50],
                "crop": None if live is None or self.crops is None else
                self.crops.match_json(live.rec, time.time_ns() if now_ns is None else now_ns)}
