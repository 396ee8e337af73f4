"""Zone events from tracks: enter, dwell, exit, approach; the allow-list; escalation of critical alerts.

:class:`ZoneMonitor` is evaluated after each fusion window on the confirmed tracks
(:meth:`ZoneMonitor.evaluate`, capture time ``stamp_ns``). Per track it keeps a
:class:`services.fusion.zone_visits.Visit` (zone bit masks), per zone: whether the track is
inside (probability >= ``p_enter``, left below ``p_exit``: hysteresis), since when (capture
ns), which rules fired, whether an approach was announced. The rules (``common/README.md``, "Zone events"):

* a track raises events in a zone only while one of the zone's rules matches it (label in
  ``classes``, belief confidence >= ``min_confidence``, speed in ``speed_mps``);
* ``zone_enter`` once per visit when it is inside and matches; severity: the highest of the
  matching rules with ``min_inside_s = 0`` (those fire with it), else ``info``;
* ``zone_dwell`` per rule with ``min_inside_s > 0`` once it has been inside that long;
* ``zone_exit`` when an announced visit ends (probability below ``p_exit``, zone schedule
  over, or the track dropped);
* ``zone_approach`` once while outside, within ``approach_m`` horizontally and the height
  band +- ``approach_m``, and heading in: a finite time to entry from the velocity (it ends
  25 % past the buffer, so noise on the buffer's edge does not repeat it; at most ``MAX_ETA_S``);
* bearing-only tracks: inside when the whole ray segment is, ``possible`` when part of it
  is; a possible event is ``info`` whatever the rule says (one ray does not place a target in
  a zone: it may be anywhere along hundreds of metres; ``uavfuse zones check`` lists the
  areas only one rooftop sees, where this happens);
* an allow-listed track (zone, time window, class, and where the entry names identifiers,
  the identifier associated with the track: :meth:`ZoneMonitor.identify`, e.g. from a Remote ID
  or ADS-B match; an entry with identifiers never matches a track without one) gets
  ``allowed`` and severity ``info``.

Critical events are registered for escalation (:meth:`register_critical`; re-notified every
``renotify_s`` of capture time by :meth:`due_escalations` until acknowledged, the track leaves
the zone or is dropped, or ``max_renotify`` is reached) in :mod:`services.fusion.escalation`,
which also resumes the unacknowledged ones after a restart (:meth:`resume`; the first
matching track inside the zone takes a resumed one over and its visit counts as announced).
Pure: the caller turns :class:`ZoneEvent` into alerts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.config import SiteConfig
from common.messages import CLASSES, SEVERITIES
from services.fusion.escalation import Escalation, Escalations
from services.fusion.track import CONFIRMED, Track
from services.fusion.zone_visits import RuleMasks, VisitTable, bits_of
from services.fusion.zones import ZoneEdges, compile_zones, inside_terms, ray_inside_fraction

__all__ = ["ZoneEvent", "ZoneMonitor"]

_RANK = {s: i for i, s in enumerate(SEVERITIES)}
LABELS = (*CLASSES, "unknown")  # a track's label; the rules' classes are among them
_LABEL_INDEX = {c: i for i, c in enumerate(LABELS)}
APPROACH_HYSTERESIS = 0.25  # an announced approach ends 25 % past the buffer
MAX_ETA_S = 1e6  # a longer time to entry (a near-still track) is no approach; the wire's eta_s bound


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


def _cap(severity: str, possible: bool) -> str:
    return "info" if possible else severity


class ZoneMonitor:
    """Zone membership, rules and events for the site's ``[[zones]]`` and ``[[allow]]``.

    A window's evaluation is a fixed number of numpy operations over tracks x zone edges (the
    geometry) and tracks x zones (the thresholds, packed into one zone bit mask per track and
    test), then the visit state machine per track on those masks (:mod:`services.fusion.zone_visits`:
    a few integer operations per rule), plus one Python step per event.
    """

    def __init__(self, site: SiteConfig):
        self.zones = list(site.zones)
        self.allow = list(site.allow)
        self.geometry = compile_zones(site) if self.zones else None
        self._edges = [ZoneEdges(self.geometry, zi) for zi in range(len(self.zones))]  # time to entry, per pair
        self.escalation = Escalations(self.zones)
        self.escalations = self.escalation.open  # alert id -> Escalation
        self.rules = RuleMasks(self.zones, LABELS, _RANK)
        z_n, self._r_n = len(self.zones), self.rules.r_n
        self.visits = VisitTable(z_n, self._r_n)
        # a (.., Z) bool array @ _bits: its zones as one integer (object dtype past 62 zones: no int64 overflow)
        self._bits = np.array([1 << i for i in range(z_n)], np.int64 if z_n <= 62 else object)
        self._zone_sets: dict[int, tuple[str, ...]] = {0: ()}
        self._zone_index = {z.name: i for i, z in enumerate(self.zones)}
        self._rule_index = {(z.name, r.name): ri for z in self.zones for ri, r in enumerate(z.rules)}
        self._p_in_bounds = np.array([[[z.p_enter for z in self.zones]], [[z.p_exit for z in self.zones]]])  # (2, 1, Z)
        approach_m = np.array([z.approach_m for z in self.zones])
        g = self.geometry
        # near the zone (approach): within m horizontally and the height band +- m; m grows by
        # APPROACH_HYSTERESIS once announced. -m, floor - m, ceiling + m for both m: (2, 1, Z) each.
        m2 = np.stack([approach_m * 1.0, approach_m * (1.0 + APPROACH_HYSTERESIS)])[:, None, :]
        self._near_bounds = (-m2, g.floor_z_m - m2, g.ceiling_z_m + m2) if g else None
        self._always_all = all(not z.schedule for z in self.zones)
        self._allow_zones = np.array([[z.name in a.zones for z in self.zones] for a in self.allow], bool)
        self._allow_cls = np.array([[not a.classes or c in a.classes for c in LABELS] for a in self.allow], bool)
        self._allow_ids = [frozenset(a.identifiers) for a in self.allow]
        self.identities: dict[int, str] = {}  # track id -> associated identifier (identify())

    def __bool__(self) -> bool:
        return bool(self.zones)

    def _active(self, stamp_ns: int) -> int:
        """The zones whose schedule is on at ``stamp_ns``, as a zone mask."""
        return sum(1 << zi for zi, z in enumerate(self.zones)
                   if not z.schedule or any(s.active(stamp_ns) for s in z.schedule))

    # -- evaluation ---------------------------------------------------------------------
    def membership(self, tracks: list[Track], x: np.ndarray | None = None):
        """(p_inside (T, Z), possible (T, Z) bool or None when every track is ranged, signed horizontal
        distance m (T, Z)) for ``tracks`` (``x``: their (T, 6) states, if the caller has stacked them)."""
        g = self.geometry
        t_n, z_n = len(tracks), len(g)
        x = np.array([t.x for t in tracks])[:, :6] if x is None else x
        if all(t.ranged for t in tracks):  # the usual case: no scatter
            p_in, signed = inside_terms(g, x[:, :3], np.array([t.P for t in tracks])[:, :3, :3])
            return p_in, None, signed
        ranged = [i for i, t in enumerate(tracks) if t.ranged]
        rays = [i for i, t in enumerate(tracks) if not t.ranged and t.last_ray is not None]
        p_in, possible = np.zeros((t_n, z_n)), np.zeros((t_n, z_n), bool)
        signed = np.full((t_n, z_n), -np.inf)
        if ranged:
            p_in[ranged], signed[ranged] = inside_terms(g, x[ranged, :3],
                                                        np.array([tracks[i].P for i in ranged])[:, :3, :3])
        if rays:
            frac = ray_inside_fraction(g, np.array([tracks[i].last_ray[0] for i in rays]),
                                       np.array([tracks[i].last_ray[1] for i in rays]))
            p_in[rays] = np.where(frac > 0, 1.0, 0.0)  # any part inside counts as in, flagged possible if not all
            possible[rays] = (frac > 0) & (frac < 1)
        return p_in, possible, signed

    def identify(self, track_id: int, identifier: str | None) -> None:
        """Associate ``identifier`` with a track (None: the association ended); allow entries with
        ``identifiers`` match only tracks associated with one of theirs. Forgotten when the track drops."""
        if identifier is None:
            self.identities.pop(track_id, None)
        else:
            self.identities[track_id] = identifier

    def _allowed(self, conf: list[Track], lab: np.ndarray, stamp_ns: int) -> np.ndarray:
        """(T, Z) index of the allow entry covering each track and zone now, -1 for none (the first listed wins)."""
        allowed = np.full((len(lab), len(self.zones)), -1)
        for ai in range(len(self.allow) - 1, -1, -1):
            if self.allow[ai].active(stamp_ns):
                who = self._allow_cls[ai][lab]
                if self._allow_ids[ai]:
                    ids = self._allow_ids[ai]
                    who = who & np.array([self.identities.get(t.track_id) in ids for t in conf], bool)
                allowed[self._allow_zones[ai][None, :] & who[:, None]] = ai
        return allowed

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
        x = np.array([t.x for t in conf])[:, :6]
        p_in, possible, signed = self.membership(conf, x)
        (enter_ok, stay_ok, near1, near2, poss, allow_ok), allowed = self._masks(conf, x, p_in, possible, signed,
                                                                                  stamp_ns)
        active = -1 if self._always_all else self._active(stamp_ns)
        xl = x.tolist()
        speeds = [math.sqrt(vx * vx + vy * vy + vz * vz) for _, _, _, vx, vy, vz in xl]
        rules, vt, slot = self.rules, self.visits, self.visits.slot
        # membership with hysteresis (an inactive zone is left); a visit that ends forgets its rules
        # (announced and fired lie within inside: only the zones left need clearing); where an
        # approach could be announced (near, outside, a rule matching, none announced yet)
        state = []
        for t, stay, enter, speed, n1, n2 in zip(conf, stay_ok, enter_ok, speeds, near1, near2):
            v = slot.get(t.track_id)
            if not (stay | enter | n1 | n2) and (v is None or not (v.inside | v.approach)):
                state.append(None)  # far from every zone and in no visit: nothing can happen to it this window
                continue
            v = v or vt.get(t.track_id)
            was = v.inside
            v.inside = now = ((was & stay) | (~was & enter)) & active
            if entered := now & ~was:
                for zi in bits_of(entered):
                    v.since_ns[zi] = stamp_ns
            exit_ev = 0
            if left := was & ~now:
                exit_ev = left & v.announced
                v.announced &= now
                v.fired = [f & now for f in v.fired]
            match, any_match = rules.match(_LABEL_INDEX[t.belief.label], t.belief.confidence, speed)
            near = ~now & ((v.approach & n2) | (~v.approach & n1)) & active
            want = near & any_match & ~v.approach
            state.append((v, now, exit_ev, match, any_match, near, want))
        if self.escalation.open and any(e.track_id is None for e in self.escalation.open.values()):
            self._bind_resumed(conf, stamp_ns, p_in, state)
        out: list[ZoneEvent] = []
        instant, timed, min_ns, none = rules.instant, rules.timed, rules.min_ns, [0] * self._r_n
        for i, (t, st) in enumerate(zip(conf, state)):
            if st is None:
                t.zones, t.zone_severity = (), SEVERITIES[0]
                continue
            v, now, exit_ev, match, any_match, near, want = st
            enter_ev = now & any_match & ~v.announced
            v.announced |= enter_ev
            new_fired, dwell, dwell_any, rank = none, none, 0, 0
            if any_match:  # per rule: fired with the entry, dwelt long enough, satisfied now
                new_fired, dwell, fired_r = [], [], v.fired
                loud = now & ~(poss[i] | allow_ok[i])  # allow-listed or possible: info
                for ri, m in enumerate(match):
                    nf = d = 0
                    if m:
                        nf = enter_ev & m & instant[ri]
                        if pending := v.announced & m & ~fired_r[ri] & timed[ri]:
                            for zi in bits_of(pending):
                                if stamp_ns - v.since_ns[zi] >= min_ns[zi][ri]:
                                    d |= 1 << zi
                        fired_r[ri] |= nf | d
                        if sat := fired_r[ri] & m & loud:
                            rank = max(rank, rules.top_rank(ri, sat))
                    new_fired.append(nf)
                    dwell.append(d)
                    dwell_any |= d
            approach_ev, eta = 0, None
            if want and t.ranged:  # heading in: a finite time to entry (bearing-only tracks: none)
                eta = {}
                for zi in bits_of(want):
                    if (e := self._edges[zi].entry_time_s(*xl[i])) <= MAX_ETA_S:
                        approach_ev |= 1 << zi
                        eta[zi] = e
            v.approach = near & (v.approach | approach_ev)
            names = self._zone_sets.get(now)
            if names is None:
                names = self._zone_sets[now] = tuple(self.zones[zi].name for zi in bits_of(now))
            t.zones, t.zone_severity = names, SEVERITIES[rank]
            ev_any = exit_ev | enter_ev | dwell_any | approach_ev
            for zi in bits_of(ev_any):
                bit = 1 << zi
                out += self._events(t, zi, exit_ev & bit, enter_ev & bit, [d & bit for d in dwell], approach_ev & bit,
                                    [nf & bit for nf in new_fired], float(p_in[i, zi]), bool(poss[i] & bit),
                                    -1 if allowed is None else int(allowed[i, zi]),
                                    eta.get(zi, math.inf) if eta else math.inf)
        return out

    def _masks(self, conf, x, p_in, possible, signed, stamp_ns):
        """Per track, the zone masks (p_in >= p_enter, >= p_exit, near at the plain and the hysteresis
        distance, possible, allow-listed), from one packing of (6, T, Z) bools; and the (T, Z) allow
        index (None without allow entries)."""
        t_n, z_n = p_in.shape
        buf = np.zeros((6, t_n, z_n), bool)
        np.greater_equal(p_in, self._p_in_bounds, out=buf[:2])
        neg_m, lo, hi = self._near_bounds
        z_m = x[:, 2:3]
        np.greater_equal(signed, neg_m, out=buf[2:4])
        buf[2:4] &= z_m >= lo
        buf[2:4] &= z_m <= hi
        if possible is not None:
            buf[4] = possible
        allowed = None
        if self.allow:
            allowed = self._allowed(conf, np.array([_LABEL_INDEX[t.belief.label] for t in conf], np.intp), stamp_ns)
            np.greater_equal(allowed, 0, out=buf[5])
        return np.dot(buf.reshape(6 * t_n, z_n), self._bits).reshape(6, t_n).tolist(), allowed  # dot: 2x matmul's speed

    def _events(self, tr, zi, exit_ev, enter_ev, dwell_ev, approach_ev, instant, p, poss, ai, eta):
        """The events of one (track, zone) in a window, in the order exit, enter, dwell, approach
        (dwell_ev, instant: per rule index, truthy where that rule dwelt / fired with the entry)."""
        zone, out = self.zones[zi], []
        allowed = self.allow[ai].name if ai >= 0 else None

        def sev(s: str) -> str:
            return "info" if allowed else _cap(s, poss)

        if exit_ev:
            out.append(ZoneEvent(tr, "zone_exit", zone.name, "info", p_inside=p, possible=poss, allowed=allowed))
            self.escalation.cancel(tr.track_id, zone.name)
        if enter_ev:
            now = [r for ri, r in enumerate(zone.rules) if instant[ri]]
            top = max(now, key=lambda r: _RANK[r.severity]) if now else None
            out.append(ZoneEvent(tr, "zone_enter", zone.name, sev(top.severity) if top else "info",
                                 rule=top.name if top else None, p_inside=p, possible=poss, allowed=allowed,
                                 renotify_s=top.renotify_s if top else 0.0,
                                 max_renotify=top.max_renotify if top else 0))
        for ri, r in enumerate(zone.rules):
            if dwell_ev[ri]:
                out.append(ZoneEvent(tr, "zone_dwell", zone.name, sev(r.severity), rule=r.name, p_inside=p,
                                     possible=poss, allowed=allowed, renotify_s=r.renotify_s,
                                     max_renotify=r.max_renotify))
        if approach_ev:
            out.append(ZoneEvent(tr, "zone_approach", zone.name, "info", p_inside=p, eta_s=round(eta, 2),
                                 allowed=allowed))
        return out

    def on_removed(self, removed: list[Track]) -> list[ZoneEvent]:
        """``zone_exit`` for dropped tracks inside an announced visit; forgets their visits."""
        out = []
        gone = {t.track_id: t for t in removed}
        for t in removed:
            t.zones, t.zone_severity = (), "info"
            v = self.visits.drop(t.track_id)
            if v is not None:
                out += [ZoneEvent(t, "zone_exit", self.zones[zi].name, "info", p_inside=0.0)
                        for zi in bits_of(v.inside & v.announced)]
        self.escalation.drop_tracks(gone)
        for tid in gone:
            self.identities.pop(tid, None)
        return out

    # -- escalation -----------------------------------------------------------------------
    def register_critical(self, alert_id: int, ev: ZoneEvent, stamp_ns: int) -> None:
        """Remember a published critical alert for re-notification (its rule's period and count)."""
        if ev.severity == "critical":
            self.escalation.register(alert_id, ev.track.track_id, ev.zone, ev.rule, ev.renotify_s, ev.max_renotify,
                                     stamp_ns)

    def acknowledge(self, alert_id: int) -> bool:
        """Stop re-notifying ``alert_id``; whether it was waiting."""
        return self.escalation.acknowledge(alert_id)

    def due_escalations(self, stamp_ns: int) -> list[Escalation]:
        """Escalations whose next re-notification is due at capture time ``stamp_ns`` (counted)."""
        return self.escalation.due(stamp_ns)

    def resume(self, rows: list[dict], now_ns: int) -> list[int]:
        """After a restart: the history's open escalations (see :mod:`services.fusion.escalation`)."""
        return self.escalation.resume(rows, now_ns)

    def _bind_resumed(self, conf, stamp_ns, p_in, state) -> None:
        """Give each resumed escalation to the likeliest matching track inside its zone; its visit is announced.

        state : per track of ``conf``, (visit, zones inside now, exits, rule matches per rule index, ...), or None
        for a track far from every zone and in no visit."""
        for esc in self.escalation.waiting(stamp_ns):
            zi = self._zone_index.get(esc.zone)
            ri = self._rule_index.get((esc.zone, esc.rule))
            if zi is None or ri is None:
                continue
            bit, best, best_p = 1 << zi, -1, -1.0
            for i, st in enumerate(state):
                if st is None:
                    continue
                v, now, _, match, *_ = st
                if now & match[ri] & ~v.announced & bit and float(p_in[i, zi]) > best_p:
                    best, best_p = i, float(p_in[i, zi])  # the first of the likeliest
            if best >= 0:
                v, _, _, match, *_ = state[best]
                v.announced |= bit
                v.fired = [f | (m & inst & bit) for f, m, inst in zip(v.fired, match, self.rules.instant)]
                v.fired[ri] |= bit
                self.escalation.bind(esc, conf[best].track_id, stamp_ns)
