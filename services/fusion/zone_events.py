"""Zone events from tracks: enter, dwell, exit, approach; the allow-list; escalation of critical alerts.

:class:`ZoneMonitor` is evaluated after each fusion window on the confirmed tracks
(:meth:`ZoneMonitor.evaluate`, capture time ``stamp_ns``). Per track it keeps
:class:`VisitTable` row, per zone: whether the track is inside (probability >= ``p_enter``, left below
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

from dataclasses import dataclass

import numpy as np

from common.config import SiteConfig
from common.messages import CLASSES, SEVERITIES
from services.fusion.escalation import Escalation, Escalations
from services.fusion.track import CONFIRMED, Track
from services.fusion.zone_visits import VisitTable
from services.fusion.zones import (
    compile_zones,
    inside_probability,
    ray_inside_fraction,
    time_to_entry_s,
)

__all__ = ["ZoneEvent", "ZoneMonitor"]

_RANK = {s: i for i, s in enumerate(SEVERITIES)}
LABELS = (*CLASSES, "unknown")  # a track's label; the rules' classes are among them
_LABEL_INDEX = {c: i for i, c in enumerate(LABELS)}
APPROACH_HYSTERESIS = 0.25  # an announced approach ends 25 % past the buffer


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

    The rules are held as (Z, R) arrays (R: the most rules of a zone; padding never matches),
    so a window's evaluation is a fixed number of numpy operations over tracks x zones x
    rules plus one Python step per event.
    """

    def __init__(self, site: SiteConfig):
        self.zones = list(site.zones)
        self.allow = list(site.allow)
        self.geometry = compile_zones(site) if self.zones else None
        self.escalation = Escalations(self.zones)
        self.escalations = self.escalation.open  # alert id -> Escalation
        z_n, r_n = len(self.zones), max((len(z.rules) for z in self.zones), default=1)
        self._r_n = r_n
        self.visits = VisitTable(z_n, r_n)
        self._bits = 1 << np.arange(z_n, dtype=np.int64)  # a track's zones inside as one integer
        self._zone_sets: dict[int, tuple[str, ...]] = {0: ()}
        self._rule_cls = np.zeros((z_n, r_n, len(LABELS)), bool)
        self._rule_conf = np.full((z_n, r_n), np.inf)
        self._rule_lo, self._rule_hi = np.zeros((z_n, r_n)), np.zeros((z_n, r_n))
        self._rule_min_ns = np.zeros((z_n, r_n))
        self._rule_rank = np.zeros((z_n, r_n), int)
        for zi, z in enumerate(self.zones):
            for ri, r in enumerate(z.rules):
                self._rule_cls[zi, ri, [LABELS.index(c) for c in r.classes]] = True
                self._rule_conf[zi, ri] = r.min_confidence
                self._rule_lo[zi, ri], self._rule_hi[zi, ri] = r.speed_mps
                self._rule_min_ns[zi, ri] = r.min_inside_s * 1e9
                self._rule_rank[zi, ri] = _RANK[r.severity]
        self._rule_cls_t = np.ascontiguousarray(self._rule_cls.transpose(2, 0, 1))  # (labels, Z, R)
        self._rule_instant, self._rule_timed = self._rule_min_ns <= 0, self._rule_min_ns > 0
        self._names = np.array([z.name for z in self.zones], object)
        self._zone_index = {z.name: i for i, z in enumerate(self.zones)}
        self._rule_index = {(z.name, r.name): ri for z in self.zones for ri, r in enumerate(z.rules)}
        self._p_enter = np.array([z.p_enter for z in self.zones])
        self._p_exit = np.array([z.p_exit for z in self.zones])
        self._approach_m = np.array([z.approach_m for z in self.zones])
        self._always = np.array([not z.schedule for z in self.zones], bool)
        self._always_all = bool(self._always.all())
        self._allow_zones = np.array([[z.name in a.zones for z in self.zones] for a in self.allow], bool)
        self._allow_cls = np.array([[not a.classes or c in a.classes for c in LABELS] for a in self.allow], bool)
        self._allow_ids = [frozenset(a.identifiers) for a in self.allow]
        self.identities: dict[int, str] = {}  # track id -> associated identifier (identify())

    def __bool__(self) -> bool:
        return bool(self.zones)

    def _active(self, stamp_ns: int) -> np.ndarray:
        if self._always.all():
            return self._always
        return np.array([not z.schedule or any(s.active(stamp_ns) for s in z.schedule) for z in self.zones])

    # -- evaluation ---------------------------------------------------------------------
    def membership(self, tracks: list[Track], x: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_inside (T, Z), possible (T, Z) bool, signed horizontal distance m (T, Z)) for ``tracks``
        (``x``: their (T, 6) states, if the caller has stacked them)."""
        g = self.geometry
        t_n, z_n = len(tracks), len(g)
        x = np.array([t.x[:6] for t in tracks]) if x is None else x
        if all(t.ranged for t in tracks):  # the usual case: no scatter
            p_in, signed = inside_probability(g, x[:, :3], np.array([t.P[:3, :3] for t in tracks]))
            return p_in, np.zeros((t_n, z_n), bool), signed
        ranged = [i for i, t in enumerate(tracks) if t.ranged]
        rays = [i for i, t in enumerate(tracks) if not t.ranged and t.last_ray is not None]
        p_in, possible = np.zeros((t_n, z_n)), np.zeros((t_n, z_n), bool)
        signed = np.full((t_n, z_n), -np.inf)
        if ranged:
            p_in[ranged], signed[ranged] = inside_probability(g, x[ranged, :3],
                                                              np.array([tracks[i].P[:3, :3] for i in ranged]))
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
        x = np.array([t.x[:6] for t in conf])
        p_in, possible, signed = self.membership(conf, x)
        active = self._active(stamp_ns)
        vt = self.visits
        rows = vt.rows([t.track_id for t in conf])
        was, announced, approach = vt.inside[rows], vt.announced[rows], vt.approach[rows]
        fired, since = vt.fired[rows], vt.since_ns[rows]
        # rules: (T, Z, R)
        lab = np.fromiter((_LABEL_INDEX[t.belief.label] for t in conf), np.intp, len(conf))
        cf = np.fromiter((t.belief.confidence for t in conf), float, len(conf))[:, None, None]
        speed = np.sqrt(np.einsum("ij,ij->i", x[:, 3:6], x[:, 3:6]))[:, None, None]
        match = (self._rule_cls_t[lab] & (cf >= self._rule_conf) & (speed >= self._rule_lo)
                 & (speed <= self._rule_hi))
        any_match = match.any(-1)
        allowed = self._allowed(conf, lab, stamp_ns) if self.allow else None
        # membership with hysteresis; an inactive zone is left
        now_in = p_in >= np.where(was, self._p_exit, self._p_enter)
        if not self._always_all:
            now_in &= active
        entered = now_in & ~was
        since = np.where(entered, stamp_ns, since)
        exit_ev = was & ~now_in & announced
        announced &= now_in
        fired &= now_in[..., None]
        if self.escalation.open and any(e.track_id is None for e in self.escalation.open.values()):
            self._bind_resumed(conf, stamp_ns, p_in, now_in, match, announced, fired)
        enter_ev = now_in & any_match & ~announced
        new_fired = enter_ev[..., None] & match & self._rule_instant
        announced |= enter_ev
        dwell_ev = ((announced[..., None] & match & ~fired & self._rule_timed)
                    & ((stamp_ns - since)[..., None] >= self._rule_min_ns))
        fired |= new_fired | dwell_ev
        m = self._approach_m * np.where(approach, 1.0 + APPROACH_HYSTERESIS, 1.0)
        z_m = x[:, 2:3]
        g = self.geometry
        near = ~now_in & (signed >= -m) & (z_m >= g.floor_z_m - m) & (z_m <= g.ceiling_z_m + m)
        if not self._always_all:
            near &= active
        want = near & any_match & ~approach
        eta = self._eta(conf, x, want) if want.any() else None
        approach_ev = want & np.isfinite(eta) if eta is not None else want & False
        approach = near & (approach | approach_ev)
        # severity of the rules satisfied now (allow-listed or possible: info)
        rank = np.where(fired & match, self._rule_rank, 0).max(-1)
        quiet = possible if allowed is None else possible | (allowed >= 0)
        rank_in = np.where(now_in & ~quiet, rank, 0).max(-1)
        vt.inside[rows], vt.announced[rows], vt.approach[rows], vt.fired[rows], vt.since_ns[rows] = (
            now_in, announced, approach, fired, since)
        bits = now_in.astype(np.int64) @ self._bits
        for t, b, r in zip(conf, bits.tolist(), rank_in.tolist()):
            names = self._zone_sets.get(b)
            if names is None:
                names = self._zone_sets[b] = tuple(self._names[(b & self._bits) != 0])
            t.zones, t.zone_severity = names, SEVERITIES[r]
        ev_any = exit_ev | enter_ev | dwell_ev.any(-1) | approach_ev
        if not ev_any.any():
            return []
        out: list[ZoneEvent] = []
        for ti, zi in zip(*np.nonzero(ev_any)):
            out += self._events(conf[ti], int(zi), exit_ev[ti, zi], enter_ev[ti, zi], dwell_ev[ti, zi],
                                approach_ev[ti, zi], new_fired[ti, zi], float(p_in[ti, zi]), bool(possible[ti, zi]),
                                -1 if allowed is None else int(allowed[ti, zi]),
                                float(eta[ti, zi]) if eta is not None else np.inf)
        return out

    def _eta(self, tracks: list[Track], x: np.ndarray, want: np.ndarray) -> np.ndarray:
        """(T, Z) time to entry, s, computed only for the ranged tracks with a ``want`` pair (inf elsewhere)."""
        eta = np.full(want.shape, np.inf)
        rows = [i for i in np.flatnonzero(want.any(1)) if tracks[i].ranged]
        if rows:
            eta[rows] = time_to_entry_s(self.geometry, x[rows, :3], x[rows, 3:6])
        return eta

    def _events(self, tr, zi, exit_ev, enter_ev, dwell_ev, approach_ev, instant, p, poss, ai, eta):
        """The events of one (track, zone) in a window, in the order exit, enter, dwell, approach."""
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
            st = self.visits.drop(t.track_id)
            if st is not None:
                out += [ZoneEvent(t, "zone_exit", self.zones[zi].name, "info", p_inside=0.0)
                        for zi in np.flatnonzero(st[0] & st[1])]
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

    def _bind_resumed(self, conf, stamp_ns, p_in, now_in, match, announced, fired) -> None:
        """Give each resumed escalation to the likeliest matching track inside its zone; its visit is announced."""
        for esc in self.escalation.waiting(stamp_ns):
            zi = self._zone_index.get(esc.zone)
            ri = self._rule_index.get((esc.zone, esc.rule))
            if zi is None or ri is None:
                continue
            cand = now_in[:, zi] & match[:, zi, ri] & ~announced[:, zi]
            if cand.any():
                ti = int(np.argmax(np.where(cand, p_in[:, zi], -1.0)))
                announced[ti, zi] = True
                fired[ti, zi] |= match[ti, zi] & self._rule_instant[zi]
                fired[ti, zi, ri] = True
                self.escalation.bind(esc, conf[ti].track_id, stamp_ns)
