"""Alerts and track lists from tracks: when to alert and what an alert carries.

Policy (``fusion.alerts`` in the site config):

* ``new`` once a track is confirmed and its class belief reaches ``min_confidence``, unless
  its label is one of ``track_only_labels`` (default ``airplane``: a track to show in the
  track list, not an alert to raise);
* ``update`` when the label changes (also to or from a track-only label, so an operator's
  view never keeps a stale UAV label), and otherwise every ``1 / update_rate_hz`` seconds of
  capture time while the track is seen and its label is not track-only (the first period
  of each track is shortened by a track-dependent fraction of up to a half, so tracks
  confirmed together do not all alert in the same window);
* ``lost`` when an alerted track is dropped (unseen for ``lose_after_s``, or merged into
  another track).

Each alert carries position (and covariance) once the track has range, the ray of a
bearing-only track, velocity, label, belief confidence, the class belief over time
(``fusion.classification``), the window's fused class scores, each contributing sensor's
scores, the rule, the contributing sensor ids, the radar->image pairs (paper Table 1) and
``degraded``: sensors that should have seen the object but are offline (or stale: token up,
nothing sent; the engine passes both). A track in the
track list carries its label, its belief and the window's fused scores likewise.

Version 3: every alert also says where (:class:`services.fusion.alert_where.AlertWhere`:
WGS84 and range/bearing from a reference point), the zones the track is in and a severity
(track alerts: the highest of the zone rules the track satisfies, ``info`` if none); zone
events (:mod:`services.fusion.zone_events`), ``escalate`` (an unacknowledged critical alert
re-notified) and ``ack`` alerts are built here too. Pure; the caller supplies the ids and
the clock.
"""

from __future__ import annotations

import math

import numpy as np

from common.config import FusionSettings
from common.messages import CLASSES, Alert, AlertAck, FusedTrack
from services.fusion.alert_where import AlertWhere
from services.fusion.data_association import image_pairs
from services.fusion.observations import SensorSuite
from services.fusion.sensor_bank import SensorBank
from services.fusion.track import CONFIRMED, Track

__all__ = ["AlertPolicy", "fused_track", "scores_dict"]


def scores_dict(v: np.ndarray | None) -> dict[str, float]:
    """(M,) scores in :data:`CLASSES` order -> the wire map; a NaN (a class not scored) is left out."""
    if v is None:
        return {}
    return {c: min(max(x, 0.0), 1.0) for c, x in zip(CLASSES, np.asarray(v, float).tolist())
            if not math.isnan(x)}  # Python min/max: np.clip's dispatch costs more than the dict on 4 values


def _vec(a) -> list[float]:
    return np.asarray(a, float).ravel().tolist()


def _geometry(tr: Track) -> dict:
    out: dict = {"v_enu_mps": None}
    if tr.ranged:  # Python floats: the same values as numpy's, without its per-call cost on 3 x 3
        x = np.asarray(tr.x, float).ravel().tolist()
        (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = np.asarray(tr.P[:3, :3], float).tolist()
        ne, ue, un = 0.5 * (c01 + c10), 0.5 * (c02 + c20), 0.5 * (c12 + c21)  # symmetrised: 0.5 (P + P')
        out["v_enu_mps"], out["p_enu_m"] = x[3:], x[:3]
        out["cov_enu_m2"] = [0.5 * (c00 + c00), ne, ue, ne, 0.5 * (c11 + c11), un, ue, un, 0.5 * (c22 + c22)]
    if tr.last_ray is not None and (tr.ray_only_window or not tr.ranged):
        out["ray_origin_enu_m"] = _vec(tr.last_ray[0])
        out["ray_dir_enu"] = _vec(tr.last_ray[1])
    return out


def _belief(tr: Track) -> dict[str, float]:
    """The track's class belief over time; empty while no window has given it a class."""
    b = tr.belief
    belief = b.belief.tolist()
    if not any(belief):
        return {}
    return {c: min(max(x, 0.0), 1.0) for c, x, k in zip(CLASSES, belief, b.known.tolist())
            if k and not math.isnan(x)}  # scores_dict of the known classes, without three numpy calls


def _recent_sensors(tr: Track, window_ns: int) -> list[str]:
    oldest = tr.newest_measurement_ns - window_ns  # integer ns: the same as newest - t <= window_ns
    return sorted([s for s, t in tr.sensors_seen_ns.items() if t >= oldest])


def fused_track(tr: Track, rule: str, window_ns: int) -> FusedTrack:
    """The wire form of one track."""
    return FusedTrack(track_id=tr.track_id, stamp_ns=max(tr.stamp_ns, 0), label=tr.belief.label,
                      class_scores=scores_dict(tr.belief.last_fused), rule=rule,
                      sensors=_recent_sensors(tr, window_ns), state=tr.state,
                      belief=_belief(tr), zones=list(tr.zones), **_geometry(tr))


class AlertPolicy:
    """Decides which tracks alert now and builds the :class:`Alert` messages.

    Parameters
    ----------
    site_name : the site id carried in every alert.
    settings : the site's fusion settings (rule, alert policy, window).
    suite : sensor models, to tell which offline sensors should have seen a track.
    first_alert_id : the next alert id (the service passes one past the history's newest).
    """

    def __init__(self, site_name: str, settings: FusionSettings, suite: SensorSuite, first_alert_id: int = 1,
                 where: AlertWhere | None = None):
        self.site_name = site_name
        self.where = where
        self.settings = settings
        self.suite = suite
        self.bank = SensorBank(suite)
        self.next_alert_id = first_alert_id
        self.window_ns = int(settings.time_window_s * 1e9)
        self.period_ns = int(1e9 / settings.alerts.update_rate_hz)

    def degraded(self, tr: Track, offline: set[str]) -> list[str]:
        out = []
        for s in sorted(offline):
            if s not in self.suite.kind_of:
                continue
            if tr.ranged:
                seen = self.suite.sees(s, tr.p_enu_m)
            elif tr.last_ray is not None:
                seen = self.suite.sees_ray(s, *tr.last_ray)
            else:
                seen = False
            if seen:
                out.append(s)
        return out

    def _image_pairs(self, tr: Track) -> dict[str, list[float]]:
        if tr.last_pair_obs is None:
            return {}
        pairs = image_pairs(*tr.last_pair_obs, self.bank)
        return {c: [*_vec(uv), *_vec(up)] for c, (uv, up, _) in pairs.items() if np.all(np.isfinite(up))}

    def _track_fields(self, tr: Track, offline: set[str]) -> tuple:
        """An alert's fields that depend on the track alone: (geometry, WGS84 (lat, lon, alt) or None, class
        scores, sensors, degraded, belief, zones)."""
        geo = _geometry(tr)
        p = geo.get("p_enu_m")
        lla = self.where.geodetic_one(p) if self.where is not None and p is not None else None
        return (geo, lla, scores_dict(tr.belief.last_fused), _recent_sensors(tr, self.window_ns),
                self.degraded(tr, offline), _belief(tr), list(tr.zones))

    def _alert(self, tr: Track, event: str, offline: set[str], now_ns: int, shared: dict | None = None,
               **extra) -> Alert:
        """One alert; ``shared`` (track id -> :meth:`_track_fields`, and -(track id + 1) -> the track's first
        alert) reuses a track's fields between the alerts of one window's zone part (the track does not change
        between them; validation copies the lists). A track's second and later zone or escalation alert there
        is a copy of its first with the event's own fields replaced (:meth:`_copy_of`)."""
        if shared is not None and (first := shared.get(-tr.track_id - 1)) is not None:
            return self._copy_of(first, shared[tr.track_id][1], tr, event, extra)
        fields = shared.get(tr.track_id) if shared is not None else None
        if fields is None:
            fields = self._track_fields(tr, offline)
            if shared is not None:
                shared[tr.track_id] = fields
        geo0, lla, class_scores, sensors, degraded, belief, zones = fields
        geo = dict(geo0)
        if self.where is not None:
            zone = extra.get("zone") or (tr.zones[0] if tr.zones else None)
            geo.update(self.where.fields(geo.get("p_enu_m"), zone, lla))
        extra.setdefault("severity", tr.zone_severity)
        track_alert = event in ("new", "update", "lost")  # zone events and escalations: no per-sensor detail
        msg = Alert(
            site=self.site_name, alert_id=self.next_alert_id, track_id=tr.track_id, event=event,
            stamp_ns=max(tr.newest_measurement_ns, 0), published_ns=max(int(now_ns), 0), label=tr.belief.label,
            confidence=min(max(float(tr.belief.confidence), 0.0), 1.0), class_scores=class_scores,
            sensor_scores={s: scores_dict(v) for s, v in tr.sensor_scores.items()} if track_alert else {},
            rule=self.settings.rule, sensors=sensors, degraded=degraded, belief=belief,
            image_pairs=self._image_pairs(tr) if track_alert else {}, zones=zones, **geo, **extra)
        self.next_alert_id += 1
        if event in ("new", "update"):
            tr.last_alert_ns = tr.newest_measurement_ns
            tr.last_alert_label = tr.belief.label
        elif shared is not None and not track_alert:
            shared[-tr.track_id - 1] = msg
        return msg

    def _copy_of(self, first: Alert, lla, tr: Track, event: str, extra: dict) -> Alert:
        """``first`` (a validated zone or escalation alert of ``tr`` from this window; ``lla``: the track's
        WGS84 position, unrounded) as the alert of ``event`` with ``extra``'s fields.

        The track fields are the same, so only the event's own fields change, each valid where it is made:
        zone, rule and allow-entry names and severities from the validated site file, a probability in
        [0, 1], a time to entry in (0, 1e6] s, alert ids, the re-notification count, the zone's reference
        point. pydantic's ``model_copy`` does not validate them again (a full validation costs ~20 us, most
        of it the pattern of each sensor id).
        """
        upd = {"alert_id": self.next_alert_id, "event": event, "zone": None, "zone_rule": None, "p_inside": None,
               "possible": False, "eta_s": None, "allowed": None, "about_alert_id": None, "renotify": 0}
        upd.update(extra)
        upd.setdefault("severity", tr.zone_severity)
        if self.where is not None and first.p_enu_m is not None:
            zone = upd["zone"] or (tr.zones[0] if tr.zones else None)
            upd.update(self.where.fields(first.p_enu_m, zone, lla))
        self.next_alert_id += 1
        return first.model_copy(update=upd)

    def on_window(self, tracks: list[Track], updated_ids: set[int], offline: set[str], now_ns: int) -> list[Alert]:
        """New and update alerts after a window (``updated_ids``: tracks seen in it)."""
        out = []
        quiet = self.settings.alerts.track_only_labels
        for tr in tracks:
            if tr.state != CONFIRMED:
                continue
            if not tr.alerted:
                if (tr.belief.label != "unknown" and tr.belief.label not in quiet
                        and tr.belief.confidence >= self.settings.alerts.min_confidence):
                    out.append(self._alert(tr, "new", offline, now_ns))
                    tr.alerted = True
                    # spread the periodic updates of tracks confirmed together over the period
                    tr.last_alert_ns -= int(((tr.track_id * 0.6180339887) % 1.0) * 0.5 * self.period_ns)
                continue
            changed = tr.belief.label != tr.last_alert_label
            due = (tr.track_id in updated_ids and tr.belief.label not in quiet
                   and tr.newest_measurement_ns - tr.last_alert_ns >= self.period_ns)
            if changed or due:
                out.append(self._alert(tr, "update", offline, now_ns))
        return out

    def on_removed(self, removed: list[Track], offline: set[str], now_ns: int) -> list[Alert]:
        """``lost`` alerts for dropped or merged tracks that had been announced."""
        return [self._alert(tr, "lost", offline, now_ns) for tr in removed if tr.alerted]

    # -- version 3: zone events, escalation, acknowledgement -----------------------------
    def zone_alerts(self, events, offline: set[str], now_ns: int, on_critical=None, shared: dict | None = None
                    ) -> list[Alert]:
        """Alerts for :class:`services.fusion.zone_events.ZoneEvent` s; ``on_critical(alert_id, event)``
        is told of each critical one (for escalation); ``shared``: see :meth:`_alert`."""
        if not events:
            return []
        out = []
        for ev in events:
            a = self._alert(ev.track, ev.event, offline, now_ns, shared, zone=ev.zone, zone_rule=ev.rule,
                            severity=ev.severity, p_inside=None if ev.p_inside is None else round(ev.p_inside, 4),
                            possible=ev.possible, eta_s=ev.eta_s, allowed=ev.allowed)
            if on_critical is not None and a.severity == "critical":
                on_critical(a.alert_id, ev)
            out.append(a)
        return out

    def escalation_alert(self, tr: Track, esc, offline: set[str], now_ns: int, shared: dict | None = None) -> Alert:
        """The ``escalate`` alert re-notifying ``esc.alert_id`` (a :class:`zone_events.Escalation`)."""
        return self._alert(tr, "escalate", offline, now_ns, shared, zone=esc.zone, zone_rule=esc.rule,
                           severity="critical",
                           about_alert_id=esc.alert_id, renotify=esc.count)

    def ack_alert(self, acked: Alert, ack: AlertAck, now_ns: int) -> Alert:
        """The ``ack`` alert for ``acked`` (the stored alert): its track and place, who and the note."""
        msg = acked.model_copy(update={
            "schema_version": 3, "alert_id": self.next_alert_id, "event": "ack", "published_ns": max(int(now_ns), 0),
            "severity": "info", "about_alert_id": acked.alert_id, "ack_by": ack.by, "ack_note": ack.note or None,
            "renotify": 0, "eta_s": None})
        self.next_alert_id += 1
        return msg
