"""Zone events from tracks: enter, dwell, exit, approach; the allow-list; escalation of critical alerts.

:class:`ZoneMonitor` is evaluated after each fusion window on the confirmed tracks
(:meth:`ZoneMonitor.evaluate`, capture time ``stamp_ns``). Per (track, zone) it keeps a
:class:`Visit`: whether the track is inside (probability >= ``p_enter``, left below
``p_exit``: hysteresis), since when (capture ns), which rules fired, whether an approach was
announced. The rules (``common/README.md``, "Zone events"):

* a track raises events in a zone only while one of the zone's rules matches it (label in
  ``classes``, belief confidence >= ``min_confidence``, speed in ``speed_mps``);
* ``zone_enter`` once per visit when it is inside and matches; severity: the highest of the
  matching rules with ``min_inside_s = 0`` (those fire with it), else ``info``;
* ``zone_dwell`` per rule with ``min_inside_s > 0`` once it has been inside that long;
* ``zone_exit`` when an announced visit ends (probability below ``p_exit``, zone schedule
  over, or the track dropped);
* ``zone_approach`` once while outside, within ``approach_m`` horizontally and the height
  band +- ``approach_m``, and heading in: a finite time to entry from the velocity (it ends
  25 % past the buffer, so noise on the buffer's edge does not repeat it);
* bearing-only tracks: inside when the whole ray segment is, ``possible`` when part of it
  is; a possible event is never ``critical`` (capped at ``warning``);
* an allow-listed track (zone, time window, class; identifiers only match tracks that
  carry one, which no sensor provides yet) gets ``allowed`` and severity ``info``.

Critical events are registered for escalation (:meth:`register_critical`) and re-notified
every ``renotify_s`` of capture time (:meth:`due_escalations`) until acknowledged
(:meth:`acknowledge`), the track leaves the zone or is dropped, or ``max_renotify`` is reached. Pure: the
caller turns :class:`ZoneEvent` into alerts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.config import SiteConfig
from common.messages import SEVERITIES
from services.fusion.track import CONFIRMED, Track
from services.fusion.zones import (
    compile_zones,
    inside_probability,
    ray_inside_fraction,
    time_to_entry_s,
)

__all__ = ["Escalation", "Visit", "ZoneEvent", "ZoneMonitor"]

_RANK = {s: i for i, s in enumerate(SEVERITIES)}
APPROACH_HYSTERESIS = 0.25  # an announced approach ends 25 % past the buffer


@dataclass
class Visit:
    """One track's state with respect to one zone (capture times in ns)."""

    inside: bool = False
    since_ns: int = 0
    announced: bool = False
    fired: set[str] = field(default_factory=set)
    approach: bool = False


@dataclass(frozen=True)
class ZoneEvent:
    """What happened: the caller makes it an :class:`common.messages.Alert`."""

    track: Track
    event: str                 # zone_enter | zone_dwell | zone_exit | zone_approach
    zone: str
    severity: str
    rule: str | None = None
    p_inside: float | None = None
    possible: bool = False
    eta_s: float | None = None
    allowed: str | None = None
    renotify_s: float = 0.0
    max_renotify: int = 0


@dataclass
class Escalation:
    """A critical alert waiting for acknowledgement."""

    alert_id: int
    track_id: int
    zone: str
    rule: str | None
    period_ns: int
    left: int
    next_ns: int
    count: int = 0


def _cap(severity: str, possible: bool) -> str:
    return "warning" if possible and severity == "critical" else severity


class ZoneMonitor:
    """Zone membership, rules and events for the site's ``[[zones]]`` and ``[[allow]]``."""

    def __init__(self, site: SiteConfig):
        self.zones = list(site.zones)
        self.allow = list(site.allow)
        self.geometry = compile_zones(site) if self.zones else None
        self.visits: dict[tuple[int, int], Visit] = {}
        self.escalations: dict[int, Escalation] = {}

    def __bool__(self) -> bool:
        return bool(self.zones)

    # -- rules -------------------------------------------------------------------------
    def _matching(self, zi: int, tr: Track, speed_mps: float) -> list:
        label, conf = tr.belief.label, float(tr.belief.confidence)
        return [r for r in self.zones[zi].rules if label in r.classes and conf >= r.min_confidence
                and r.speed_mps[0] <= speed_mps <= r.speed_mps[1]]

    def _allowed(self, zone: str, tr: Track, stamp_ns: int) -> str | None:
        for a in self.allow:
            if zone in a.zones and (not a.classes or tr.belief.label in a.classes) and not a.identifiers \
                    and a.active(stamp_ns):
                return a.name
        return None

    def _active(self, stamp_ns: int) -> np.ndarray:
        return np.array([not z.schedule or any(s.active(stamp_ns) for s in z.schedule) for z in self.zones])

    # -- evaluation ---------------------------------------------------------------------
    def membership(self, tracks: list[Track]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p_inside (T, Z), possible (T, Z) bool, signed distance m (T, Z), eta s (T, Z)) for ``tracks``."""
        g = self.geometry
        t_n, z_n = len(tracks), len(g)
        p_in, possible = np.zeros((t_n, z_n)), np.zeros((t_n, z_n), bool)
        signed, eta = np.full((t_n, z_n), -np.inf), np.full((t_n, z_n), np.inf)
        ranged = [i for i, t in enumerate(tracks) if t.ranged]
        if ranged:
            p = np.array([tracks[i].x[:3] for i in ranged])
            cov = np.array([tracks[i].P[:3, :3] for i in ranged])
            v = np.array([tracks[i].x[3:] for i in ranged])
            p_in[ranged], signed[ranged] = inside_probability(g, p, cov)
            eta[ranged] = time_to_entry_s(g, p, v)
        rays = [i for i, t in enumerate(tracks) if not t.ranged and t.last_ray is not None]
        if rays:
            frac = ray_inside_fraction(g, np.array([tracks[i].last_ray[0] for i in rays]),
                                       np.array([tracks[i].last_ray[1] for i in rays]))
            p_in[rays] = np.where(frac > 0, 1.0, 0.0)  # any part inside counts as in, flagged possible if not all
            possible[rays] = (frac > 0) & (frac < 1)
        return p_in, possible, signed, eta

    def evaluate(self, tracks: list[Track], stamp_ns: int) -> list[ZoneEvent]:
        """Update every confirmed track's visits; the events, in track then zone order.

        Sets ``track.zones`` (names inside now) and ``track.zone_severity`` (highest severity of
        the rules it satisfies now, ``info`` if none) for the track alerts.
        """
        if not self.zones:
            return []
        conf = [t for t in tracks if t.state == CONFIRMED]
        if not conf:
            return []
        p_in, possible, signed, eta = self.membership(conf)
        active = self._active(stamp_ns)
        g, out = self.geometry, []
        for ti, tr in enumerate(conf):
            speed = float(np.linalg.norm(tr.x[3:]))
            names, top = [], "info"
            z_m = float(tr.x[2])
            for zi, zone in enumerate(self.zones):
                key = (tr.track_id, zi)
                vis = self.visits.get(key)
                p = float(p_in[ti, zi]) if active[zi] else 0.0
                was = vis is not None and vis.inside
                now_in = p >= (zone.p_exit if was else zone.p_enter)
                if vis is None:
                    if not now_in and signed[ti, zi] < -zone.approach_m:
                        continue  # far away, never inside: nothing to remember
                    vis = self.visits[key] = Visit()
                rules = self._matching(zi, tr, speed)
                poss = bool(possible[ti, zi])
                allowed = self._allowed(zone.name, tr, stamp_ns) if rules else None
                if now_in:
                    names.append(zone.name)
                    if not was:
                        vis.inside, vis.since_ns, vis.approach = True, stamp_ns, False
                    out += self._inside_events(tr, zi, vis, rules, p, poss, allowed, stamp_ns)
                    for r in rules:
                        if r.name in vis.fired and not allowed:
                            top = max(top, _cap(r.severity, poss), key=_RANK.get)
                    continue
                if was:
                    vis.inside = False
                    if vis.announced:
                        out.append(ZoneEvent(tr, "zone_exit", zone.name, "info", p_inside=p, possible=poss,
                                             allowed=allowed))
                        self._cancel(tr.track_id, zone.name)
                    vis.announced, vis.fired = False, set()
                # approach: in the buffer (and height band +- buffer), heading in; left again only past
                # the buffer plus APPROACH_HYSTERESIS of it, so noise on the buffer's edge does not repeat it
                m = zone.approach_m * (1.0 + APPROACH_HYSTERESIS if vis.approach else 1.0)
                near = (signed[ti, zi] >= -m and active[zi]
                        and g.floor_z_m[zi] - m <= z_m <= g.ceiling_z_m[zi] + m)
                e = float(eta[ti, zi])
                if near and rules and not vis.approach and np.isfinite(e):
                    vis.approach = True
                    out.append(ZoneEvent(tr, "zone_approach", zone.name, "info", p_inside=p, eta_s=round(e, 2),
                                         allowed=allowed))
                elif not near:
                    vis.approach = False
            tr.zones, tr.zone_severity = tuple(names), top
        return out

    def _inside_events(self, tr, zi, vis, rules, p, poss, allowed, stamp_ns) -> list[ZoneEvent]:
        zone, out = self.zones[zi], []
        if not rules:
            return out
        sev = (lambda s: "info") if allowed else (lambda s: _cap(s, poss))
        if not vis.announced:
            vis.announced = True
            now = [r for r in rules if r.min_inside_s <= 0]
            top = max(now, key=lambda r: _RANK[r.severity]) if now else None
            vis.fired |= {r.name for r in now}
            out.append(ZoneEvent(tr, "zone_enter", zone.name, sev(top.severity) if top else "info",
                                 rule=top.name if top else None, p_inside=p, possible=poss, allowed=allowed,
                                 renotify_s=top.renotify_s if top else 0.0,
                                 max_renotify=top.max_renotify if top else 0))
        for r in rules:
            if r.name not in vis.fired and r.min_inside_s > 0 and stamp_ns - vis.since_ns >= r.min_inside_s * 1e9:
                vis.fired.add(r.name)
                out.append(ZoneEvent(tr, "zone_dwell", zone.name, sev(r.severity), rule=r.name, p_inside=p,
                                     possible=poss, allowed=allowed, renotify_s=r.renotify_s,
                                     max_renotify=r.max_renotify))
        return out

    def on_removed(self, removed: list[Track]) -> list[ZoneEvent]:
        """``zone_exit`` for dropped tracks inside an announced visit; forgets their visits."""
        out = []
        gone = {t.track_id: t for t in removed}
        for t in removed:
            t.zones, t.zone_severity = (), "info"
        for (tid, zi), vis in list(self.visits.items()):
            if tid in gone:
                if vis.inside and vis.announced:
                    out.append(ZoneEvent(gone[tid], "zone_exit", self.zones[zi].name, "info", p_inside=0.0))
                del self.visits[(tid, zi)]
        for aid, esc in list(self.escalations.items()):
            if esc.track_id in gone:
                del self.escalations[aid]
        return out

    # -- escalation -----------------------------------------------------------------------
    def register_critical(self, alert_id: int, ev: ZoneEvent, stamp_ns: int) -> None:
        """Remember a published critical alert for re-notification (its rule's period and count)."""
        if ev.severity == "critical" and ev.renotify_s > 0 and ev.max_renotify > 0:
            period = int(ev.renotify_s * 1e9)
            self.escalations[alert_id] = Escalation(alert_id, ev.track.track_id, ev.zone, ev.rule, period,
                                                    ev.max_renotify, stamp_ns + period)

    def _cancel(self, track_id: int, zone: str) -> None:
        for aid in [a for a, e in self.escalations.items() if e.track_id == track_id and e.zone == zone]:
            del self.escalations[aid]

    def acknowledge(self, alert_id: int) -> bool:
        """Stop re-notifying ``alert_id``; whether it was waiting."""
        return self.escalations.pop(alert_id, None) is not None

    def due_escalations(self, stamp_ns: int) -> list[Escalation]:
        """Escalations whose next re-notification is due at capture time ``stamp_ns`` (counted)."""
        out = []
        for aid, esc in list(self.escalations.items()):
            if stamp_ns >= esc.next_ns:
                esc.count += 1
                esc.left -= 1
                esc.next_ns = stamp_ns + esc.period_ns
                out.append(esc)
                if esc.left <= 0:
                    del self.escalations[aid]
        return out
