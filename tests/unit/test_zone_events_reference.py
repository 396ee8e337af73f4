"""ZoneMonitor.evaluate against a straightforward per-(track, zone) reference on a fixed random scenario.

The reference below is the rules of :mod:`services.fusion.zone_events` written out one track and
one zone at a time (the geometry through the public per-track functions of
:mod:`services.fusion.zones`); the monitor evaluates all tracks at once on zone bit masks. Both
see the same ~200 windows: tracks of every label, confidence and covariance wandering in and
out of the demo site's zones plus a scheduled zone with a speed band and a timed rule,
bearing-only tracks, an allow-list entry with identifiers, tracks dropped and new ones
appearing. Every event (kind, zone, severity, rule, p_inside, possible, eta, allowed, re-notify
settings) and every track's zones and severity must agree.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from common.config import load_toml, validate_site
from common.messages import SEVERITIES
from services.fusion import zones as geometry
from services.fusion.classification import ClassBelief
from services.fusion.track import CONFIRMED, Track
from services.fusion.zone_events import ZoneMonitor
from tests.unit.test_fusion_zones import DEMO, S

LABELS = ("helicopter", "quadrotor", "bird", "airplane", "unknown")
RANK = {s: i for i, s in enumerate(SEVERITIES)}


def _site():
    data = copy.deepcopy(load_toml(DEMO))
    data["zones"].append({
        "name": "yard", "polygon_enu_m": [[80.0, 60.0], [200.0, 60.0], [200.0, 160.0], [80.0, 160.0]],
        "floor_m": 10.0, "ceiling_m": 90.0, "heights_above": "origin", "approach_m": 25.0, "p_enter": 0.6,
        "p_exit": 0.4, "schedule": [{"start": "00:01", "end": "24:00"}],
        "rules": [{"name": "birds", "classes": ["bird"], "min_confidence": 0.0, "severity": "info"},
                  {"name": "fast", "classes": ["quadrotor", "unknown"], "min_confidence": 0.0,
                   "speed_mps": [3.0, 12.0], "severity": "warning"},
                  {"name": "stay", "classes": ["quadrotor", "helicopter"], "min_confidence": 0.6,
                   "min_inside_s": 2.0, "severity": "critical", "renotify_s": 5.0}]})
    data["allow"].append({"name": "survey", "zones": ["yard", "stadium"], "identifiers": ["RID-7"],
                          "schedule": [{"start": "00:00", "end": "24:00"}]})
    return validate_site(data)


def _track(tid, rng) -> Track:
    label = LABELS[int(rng.choice(len(LABELS), p=[0.2, 0.4, 0.15, 0.1, 0.15]))]
    b = ClassBelief()
    b.label = label
    b.belief[:] = 0.0
    b.known[:] = True
    if label != "unknown":
        b.belief[LABELS.index(label)] = rng.uniform(0.3, 1.0)
    x = np.array([*rng.uniform([0.0, -20.0, 0.0], [230.0, 200.0, 160.0]), *rng.normal(0.0, 5.0, 3)])
    P = np.diag(np.r_[np.full(2, rng.uniform(0.3, 12.0)), rng.uniform(0.3, 8.0), np.ones(3)] ** 2)
    P[0, 1] = P[1, 0] = 0.3 * P[0, 0]
    ranged = rng.random() > 0.15
    tr = Track(tid, x, P, 0, 0, b, state=CONFIRMED, ranged=ranged)
    if not ranged:
        tr.last_ray = (np.array([*rng.uniform(60.0, 150.0, 2), 2.0]), np.array([0.0, 0.6, 0.8]))
    return tr


def _scenario(seed=3, windows=240, dt_s=0.25):
    """Yields (stamp_ns, live tracks, removed tracks), moving the tracks between windows."""
    rng = np.random.default_rng(seed)
    live = [_track(i, rng) for i in range(16)]
    nxt = 16
    for w in range(windows):
        removed = []
        for t in live:  # a random walk of the velocity, pulled back towards the zones
            t.x[3:6] += rng.normal(0.0, 0.7, 3) - 0.01 * (t.x[:3] - (115.0, 95.0, 60.0))
            t.x[:3] += dt_s * t.x[3:6]
            if not t.ranged and t.last_ray is not None:
                t.last_ray = (t.last_ray[0] + dt_s * t.x[3:6] * np.r_[1.0, 1.0, 0.0], t.last_ray[1])
        if w % 12 == 11:
            removed = [live.pop(int(rng.integers(len(live))))]
            live.append(_track(nxt, rng))
            nxt += 1
        yield int((w * dt_s + 30.0) * S), list(live), removed  # 30 .. 80 s: the yard opens at 60 s


def _reference(site, windows, identities):
    """The rules per track and zone, one at a time (see the module docstring of zone_events); yields
    per window (the window, its events, {track id: (zones, severity)})."""
    g, zones, allow = geometry.compile_zones(site), site.zones, site.allow
    state: dict = {}
    for stamp, tracks, removed in windows:
        evs, seen = [], {}
        for t in tracks:
            x = t.x
            if t.ranged:
                p, sd = (a[0] for a in geometry.inside_probability(g, x[None, :3], t.P[None, :3, :3]))
                poss, eta = [False] * len(zones), geometry.time_to_entry_s(g, x[None, :3], x[None, 3:6])[0]
            else:
                frac = geometry.ray_inside_fraction(g, t.last_ray[0][None], t.last_ray[1][None])[0]
                p, poss = (frac > 0).astype(float), (frac > 0) & (frac < 1)
                sd, eta = [-math.inf] * len(zones), [math.inf] * len(zones)
            speed, label, conf = float(np.linalg.norm(x[3:6])), t.belief.label, t.belief.confidence
            names, rank = [], 0
            for zi, z in enumerate(zones):
                s = state.setdefault((t.track_id, zi), {"in": False, "ann": False, "app": False, "since": 0,
                                                        "fired": set()})
                active = not z.schedule or any(sc.active(stamp) for sc in z.schedule)
                match = [ri for ri, r in enumerate(z.rules) if label in r.classes and conf >= r.min_confidence
                         and r.speed_mps[0] <= speed <= r.speed_mps[1]]
                allowed = next((a.name for a in allow if a.active(stamp) and z.name in a.zones
                                and (not a.classes or label in a.classes)
                                and (not a.identifiers or identities.get(t.track_id) in a.identifiers)), None)

                def sev(r, allowed=allowed, possible=bool(poss[zi])):
                    return "info" if allowed or possible else r.severity

                common = {"p": float(p[zi]), "possible": bool(poss[zi]), "allowed": allowed}
                inside = active and p[zi] >= (z.p_exit if s["in"] else z.p_enter)
                if inside and not s["in"]:
                    s["since"] = stamp
                if s["in"] and not inside and s["ann"]:
                    evs.append((t.track_id, "zone_exit", z.name, "info", None, common, None, 0.0, 0))
                if not inside:
                    s["ann"], s["fired"] = False, set()
                if inside and match and not s["ann"]:
                    instant = [ri for ri in match if z.rules[ri].min_inside_s <= 0]
                    top = max((z.rules[ri] for ri in instant), key=lambda r: RANK[r.severity], default=None)
                    evs.append((t.track_id, "zone_enter", z.name, sev(top) if top else "info", top and top.name,
                                common, None, top.renotify_s if top else 0.0, top.max_renotify if top else 0))
                    s["ann"] = True
                    s["fired"] |= set(instant)
                for ri in match:
                    r = z.rules[ri]
                    if (s["ann"] and r.min_inside_s > 0 and ri not in s["fired"]
                            and stamp - s["since"] >= r.min_inside_s * 1e9):
                        evs.append((t.track_id, "zone_dwell", z.name, sev(r), r.name, common, None, r.renotify_s,
                                    r.max_renotify))
                        s["fired"].add(ri)
                m = z.approach_m * (1.25 if s["app"] else 1.0)
                near = (active and not inside and sd[zi] >= -m
                        and g.floor_z_m[zi] - m <= x[2] <= g.ceiling_z_m[zi] + m)
                fire = near and bool(match) and not s["app"] and math.isfinite(eta[zi])
                if fire:
                    evs.append((t.track_id, "zone_approach", z.name, "info", None,
                                {**common, "possible": False}, round(float(eta[zi]), 2), 0.0, 0))
                s["app"], s["in"] = near and (s["app"] or fire), inside
                if inside:
                    names.append(z.name)
                    if not (poss[zi] or allowed):
                        rank = max([rank] + [RANK[z.rules[ri].severity] for ri in match if ri in s["fired"]])
            seen[t.track_id] = (tuple(names), SEVERITIES[rank])
        for t in removed:
            for zi, z in enumerate(zones):
                s = state.pop((t.track_id, zi), None)
                if s and s["in"] and s["ann"]:
                    evs.append((t.track_id, "zone_exit", z.name, "info", None,
                                {"p": 0.0, "possible": False, "allowed": None}, None, 0.0, 0))
        yield (stamp, tracks, removed), evs, seen


def _flat(ev):
    return (ev.track.track_id, ev.event, ev.zone, ev.severity, ev.rule,
            {"p": ev.p_inside, "possible": ev.possible, "allowed": ev.allowed}, ev.eta_s, ev.renotify_s,
            ev.max_renotify)


def test_evaluate_agrees_with_the_per_track_reference_event_for_event():
    site = _site()
    identities = {3: "RID-7", 5: "RID-8"}
    mon = ZoneMonitor(site)
    for tid, ident in identities.items():
        mon.identify(tid, ident)
    kinds: dict[str, int] = {}
    allowed = possible = 0
    for (stamp, tracks, removed), ref_evs, ref_seen in _reference(site, _scenario(), identities):
        got = [_flat(e) for e in mon.evaluate(tracks, stamp)] + [_flat(e) for e in mon.on_removed(removed)]
        assert len(got) == len(ref_evs), (stamp / S, got, ref_evs)
        for a, b in zip(got, ref_evs):
            assert a[:5] == b[:5] and a[6:] == b[6:], (stamp / S, a, b)
            assert a[5]["p"] == pytest.approx(b[5]["p"], abs=1e-12)
            assert a[5]["possible"] == b[5]["possible"] and a[5]["allowed"] == b[5]["allowed"]
            kinds[a[1]] = kinds.get(a[1], 0) + 1
            allowed, possible = allowed + bool(a[5]["allowed"]), possible + a[5]["possible"]
        assert {t.track_id: (t.zones, t.zone_severity) for t in tracks} == ref_seen, stamp / S
    # the scenario exercises every kind of event, and the allow-list and bearing-only paths
    assert all(kinds.get(k, 0) >= 3 for k in ("zone_enter", "zone_dwell", "zone_exit", "zone_approach")), kinds
    assert allowed and possible, (allowed, possible)


def test_the_alert_where_fields_agree_with_the_vectorised_expansion():
    from common.config import load_site
    from services.fusion.alert_where import AlertWhere

    w = AlertWhere(load_site(DEMO))
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-4900, 4900, (200, 2)), rng.uniform(-50, 1500, 200)])
    p = np.vstack([p, [[20_000.0, -15_000.0, 300.0]]])  # beyond the local radius: pymap3d itself
    one = np.array([w._geodetic_one(*q) for q in p.tolist()])
    assert np.abs(one[:, :2] - w.geodetic(p)[:, :2]).max() < 1e-11 and np.abs(one[:, 2] - w.geodetic(p)[:, 2]).max() < 1e-6
