"""Zone geometry and zone events: probability inside, bearing-only rays, rules, allow-list, escalation."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from common.config import load_toml, validate_site
from services.fusion.classification import ClassBelief
from services.fusion.track import CONFIRMED, Track
from services.fusion.zone_events import ZoneMonitor
from services.fusion.zones import (
    ZoneEdges,
    compile_zones,
    inside_probability,
    ray_inside_fraction,
    time_to_entry_s,
)

DEMO = Path(__file__).resolve().parents[2] / "deploy" / "sites" / "demo.toml"
S = 1_000_000_000


def _site(**zone0):
    data = copy.deepcopy(load_toml(DEMO))
    data["zones"][0].update(zone0)
    return validate_site(data)


def _track(tid, p, v=(0.0, 0.0, 0.0), sigma_m=1.0, label="quadrotor", conf=0.9, ranged=True, ray=None) -> Track:
    b = ClassBelief()
    b.label = label
    b.belief[:] = 0.0
    b.known[:] = True
    b.belief[["helicopter", "quadrotor", "bird", "airplane"].index(label)] = conf
    P = np.eye(6) * sigma_m ** 2
    tr = Track(tid, np.array([*p, *v], float), P, 0, 0, b, state=CONFIRMED, ranged=ranged)
    tr.last_ray = ray
    return tr


def test_probability_inside_follows_the_covariance_across_an_edge():
    g = compile_zones(_site())  # stadium: bottom edge y = 35 from x 55 to 145
    p = np.array([[100.0, 35.0, 50.0], [100.0, 37.0, 50.0], [100.0, 33.0, 50.0], [100.0, 70.0, 50.0]])
    sharp = inside_probability(g, p, np.tile(np.eye(3) * 1.0, (4, 1, 1)))[0][:, 0]
    wide = inside_probability(g, p, np.tile(np.eye(3) * 100.0, (4, 1, 1)))[0][:, 0]
    assert sharp[0] == pytest.approx(0.5, abs=1e-6) and sharp[1] == pytest.approx(0.977, abs=1e-3)
    assert sharp[2] == pytest.approx(0.023, abs=1e-3) and sharp[3] > 0.999
    assert wide[1] == pytest.approx(0.579, abs=1e-3)  # 2 m in, 10 m sigma: barely more than even
    # the ceiling (120 m) works the same way vertically
    top = inside_probability(g, np.array([[100.0, 70.0, 120.0]]), np.eye(3)[None] * 4.0)[0][0, 0]
    assert top == pytest.approx(0.5, abs=1e-3)


def test_time_to_entry_from_the_velocity():
    g = compile_zones(_site())
    eta = time_to_entry_s(g, np.array([[100.0, 15.0, 50.0], [100.0, 15.0, 50.0], [100.0, 15.0, 200.0]]),
                          np.array([[0.0, 4.0, 0.0], [0.0, -4.0, 0.0], [0.0, 4.0, 0.0]]))[:, 0]
    assert eta[0] == pytest.approx(5.0) and np.isinf(eta[1]) and np.isinf(eta[2])  # away; above the ceiling


def test_one_pair_time_to_entry_is_bit_for_bit_the_vectorised_one():
    """ZoneEdges.entry_time_s (fusion's per-pair time to entry, with its shortcuts to inf) against
    time_to_entry_s: the same floats, on random paths, grid points, zero and tiny velocities, level flight."""
    g = compile_zones(_site())
    edges = [ZoneEdges(g, zi) for zi in range(len(g))]
    rng = np.random.default_rng(5)
    lo, hi = g.a_m.min(0) - 150.0, g.a_m.max(0) + 150.0
    finite = 0
    for trial in range(300):
        p = np.c_[rng.uniform(lo, hi, (8, 2)), rng.uniform(-20.0, 200.0, 8)]
        v = rng.normal(0.0, 6.0, (8, 3)) * rng.choice([1e-7, 1e-3, 1.0, 30.0], (8, 1))
        if trial % 3 == 0:
            p[:, :2] = np.round(p[:, :2] / 5.0) * 5.0
        if trial % 4 == 0:
            v[:, trial % 3] = 0.0
        if trial % 5 == 0:
            v[:, 2], p[:, 2] = 0.0, rng.choice([*g.floor_z_m, *g.ceiling_z_m], 8)
        with np.errstate(all="ignore"):
            ref = time_to_entry_s(g, p, v)
        for i in range(8):
            got = [e.entry_time_s(*p[i].tolist(), *v[i].tolist()) for e in edges]
            assert np.asarray(got).tobytes() == ref[i].tobytes()
            finite += int(np.isfinite(ref[i]).sum())
    assert finite > 100  # the comparison covers paths that do enter


def test_a_bearing_only_ray_is_inside_only_when_its_whole_segment_is():
    g = compile_zones(_site(camera_range_m=30.0))
    up = np.array([[0.0, 0.0, 1.0]])
    frac = ray_inside_fraction(g, np.array([[100.0, 70.0, 10.0]]), up)[0, 0]   # 15..40 m up, all inside
    part = ray_inside_fraction(g, np.array([[100.0, 70.0, 100.0]]), up)[0, 0]  # 105..130 m: crosses the ceiling
    out = ray_inside_fraction(g, np.array([[0.0, 0.0, 10.0]]), up)[0, 0]
    assert frac == 1.0 and 0 < part < 1 and out == 0.0


def _run(mon, tracks, t0_s, t1_s, step_s=0.5, move=None):
    evs = []
    for t in np.arange(t0_s, t1_s, step_s):
        if move:
            move(t)
        evs += [(round(t, 2), e) for e in mon.evaluate(tracks, int(t * S))]
    return evs


def test_enter_dwell_exit_with_rules_severity_and_hysteresis():
    mon = ZoneMonitor(_site())
    tr = _track(1, (100.0, 20.0, 50.0), v=(0.0, 5.0, 0.0))
    bird = _track(2, (100.0, 70.0, 50.0), label="bird")

    def move(t):
        tr.x[1] = 20.0 + 5.0 * t if t < 8 else 60.0 - 10.0 * (t - 8)

    evs = _run(mon, [tr, bird], 0.0, 12.0, move=move)
    kinds = [(t, e.event, e.severity, e.rule) for t, e in evs]
    assert kinds[0][1] == "zone_approach" and kinds[0][0] == 0.0
    enter = [k for k in kinds if k[1] == "zone_enter"]
    assert enter == [(3.0, "zone_enter", "warning", "uav-inside")]  # y = 35, on the edge: p = 0.5 = p_enter
    dwell = [k for k in kinds if k[1] == "zone_dwell"]
    assert dwell == [(8.0, "zone_dwell", "critical", "uav-loiter")]  # 5 s after entry
    exits = [k for k in kinds if k[1] == "zone_exit"]
    assert exits == [(11.0, "zone_exit", "info", None)]  # y = 35 at 10.5 (p 0.5 > p_exit 0.3): out at 11
    assert all(e.track is tr for _, e in evs)  # the bird matches no rule: no events
    assert bird.zones == ("stadium",) and bird.zone_severity == "info"


def test_a_near_still_track_heading_in_is_no_approach_past_the_wires_time_to_entry_bound():
    """15 m out at 1 um/s: 1.5e7 s to entry, past the alert's eta_s bound (1e6 s); at 0.1 mm/s it is 1.5e5 s."""
    for v, expect in ((1e-6, []), (1e-4, [150000.0])):
        evs = _run(ZoneMonitor(_site()), [_track(1, (100.0, 20.0, 50.0), v=(0.0, v, 0.0))], 0.0, 1.0)
        assert [e.eta_s for _, e in evs if e.event == "zone_approach"] == pytest.approx(expect)


def test_a_tracks_zone_alerts_in_one_window_sharing_its_fields_are_those_built_one_by_one():
    from common.codec import encode
    from services.fusion.engine import build_engine

    site = _site()
    tracks = [_track(1, (100.0, 70.0, 50.0), v=(0.0, 5.0, 0.0)), _track(2, (90.0, 60.0, 40.0), sigma_m=3.0)]
    tracks[0].sensors_seen_ns = {c.id: 0 for c in site.cameras}
    events = ZoneMonitor(site).evaluate(tracks, 0)
    other = site.zones[1].name  # each track again about another zone (its own reference point)
    events = events + [dataclasses.replace(e, zone=other) for e in events]
    assert {e.track.track_id for e in events} == {1, 2}
    from common.messages import Alert
    from services.fusion.escalation import Escalation

    esc = Escalation(7, 1, site.zones[0].name, site.zones[0].rules[0].name, S, 3, 0, count=2)
    built = []
    for shared in ({}, None):  # shared: a track's later alerts are copies of its first with the event's fields
        policy = build_engine(site).policy
        alerts = [policy.escalation_alert(tracks[0], esc, {site.cameras[0].id}, 5 * S, shared)]
        alerts += policy.zone_alerts(events, {site.cameras[0].id}, 5 * S, shared=shared)
        assert all(Alert.model_validate(a.model_dump()) == a for a in alerts)  # each copy passes validation
        built.append([encode(a) for a in alerts])
    assert built[0] == built[1] and len(built[0]) == len(events) + 1


def test_an_allow_listed_flight_and_a_possible_ray_are_info():
    site = _site(camera_range_m=30.0)
    mon = ZoneMonitor(site)
    heli = _track(1, (100.0, 70.0, 50.0), label="helicopter")
    ray = _track(2, (100.0, 70.0, 110.0), ranged=False, ray=(np.array([100.0, 70.0, 100.0]), np.array([0.0, 0.0, 1.0])))
    evs = _run(mon, [heli, ray], 0.0, 7.0)
    h = [e for _, e in evs if e.track is heli]
    assert {e.event for e in h} == {"zone_enter", "zone_dwell"} and {e.severity for e in h} == {"info"}
    assert {e.allowed for e in h} == {"police-heli"}
    r = [e for _, e in evs if e.track is ray]
    assert r and all(e.possible for e in r) and {e.severity for e in r} == {"info"}  # warning / critical rules
    assert {e.rule for e in r} == {"uav-inside", "uav-loiter"} and ray.zone_severity == "info"


def test_critical_alerts_are_renotified_until_acknowledged_or_exit():
    mon = ZoneMonitor(_site())
    tr = _track(1, (100.0, 70.0, 50.0))
    evs = _run(mon, [tr], 0.0, 6.0)
    dwell = next(e for _, e in evs if e.event == "zone_dwell")
    mon.register_critical(41, dwell, 5 * S)
    assert mon.due_escalations(24 * S) == []
    first = mon.due_escalations(25 * S)
    assert [(e.alert_id, e.count) for e in first] == [(41, 1)]
    assert mon.due_escalations(30 * S) == [] and mon.due_escalations(45 * S)[0].count == 2
    assert mon.acknowledge(41) and not mon.acknowledge(41) and mon.due_escalations(90 * S) == []
    mon.register_critical(42, dwell, 5 * S)
    tr.x[:3] = [0.0, -200.0, 50.0]
    exits = [e for _, e in _run(mon, [tr], 6.0, 7.0) if e.event == "zone_exit"]
    assert exits and mon.due_escalations(90 * S) == []


def test_an_inactive_schedule_raises_nothing():
    mon = ZoneMonitor(_site(schedule=[{"days": ["mon"], "start": "00:00", "end": "00:01"}]))
    tr = _track(1, (100.0, 70.0, 50.0))
    assert _run(mon, [tr], 3 * 86400.0, 3 * 86400.0 + 5) == []  # 1970-01-04 was a Sunday


def _hover_run(ack: bool):
    from common.config import load_site
    from services.evaluation.synthetic import DetectionSynth, SyntheticTarget, run_synthetic
    from services.fusion.engine import build_engine

    site = load_site(DEMO)
    eng = build_engine(site)
    step = eng.step

    def step_and_ack(now_ns):  # an operator who acknowledges every critical alert at once
        out = step(now_ns)
        for a in out.alerts:
            if ack and a.severity == "critical" and a.event != "escalate":
                eng.acknowledge(a.alert_id)
        return out

    eng.step = step_and_ack
    t0 = 1_800_000_000_000_000_000
    target = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.zeros(3), t0)
    out = run_synthetic(eng, DetectionSynth(site, np.random.default_rng(4)), [target], t0, 28.0, camera_fps=2.0,
                        radar_hz=1.0, tick_s=0.1)
    return out["alerts"], t0


def test_the_engine_renotifies_an_unacknowledged_critical_alert_and_stops_once_acknowledged():
    alerts, _t0 = _hover_run(ack=False)
    dwell = [a for a in alerts if a.event == "zone_dwell"]
    assert len(dwell) == 1 and dwell[0].severity == "critical" and dwell[0].lat_deg is not None
    esc = [a for a in alerts if a.event == "escalate"]
    assert esc and all(a.about_alert_id == dwell[0].alert_id and a.severity == "critical" for a in esc)
    assert [a.renotify for a in esc] == list(range(1, len(esc) + 1))
    assert (esc[0].stamp_ns - dwell[0].stamp_ns) * 1e-9 == pytest.approx(20.0, abs=1.1)  # the rule's renotify_s
    acked, _ = _hover_run(ack=True)
    assert [a for a in acked if a.event == "zone_dwell"] and not [a for a in acked if a.event == "escalate"]


def test_alert_wgs84_agrees_with_pymap3d_within_the_local_radius_and_beyond():
    from common.config import load_site
    from services.fusion.alert_where import AlertWhere

    w = AlertWhere(load_site(DEMO))
    rng = np.random.default_rng(0)
    near = np.column_stack([rng.uniform(-3500, 3500, (500, 2)), rng.uniform(-50, 1500, 500)])
    far = np.array([[20_000.0, -15_000.0, 300.0]])
    for p, tol_deg, tol_m in ((near, 5e-8, 0.005), (far, 1e-12, 1e-6)):
        a, b = w.geodetic(p), w._exact(p)
        assert np.abs(a[:, :2] - b[:, :2]).max() < tol_deg and np.abs(a[:, 2] - b[:, 2]).max() < tol_m
    f = w.fields([0.0, 100.0, 50.0], None)
    assert f["ref_name"] == "origin" and f["ref_range_m"] == 100.0 and f["ref_bearing_deg"] == 0.0
    assert f["lat_deg"] == pytest.approx(51.5074 + 100 / 111_260, abs=2e-6) and f["alt_m"] == pytest.approx(61.0, abs=0.01)


def test_an_allow_entry_with_identifiers_matches_only_a_track_associated_with_one_of_them():
    data = copy.deepcopy(load_toml(DEMO))
    data["allow"].append({"name": "survey", "zones": ["stadium"], "identifiers": ["RID-123"],
                          "schedule": [{"start": "00:00", "end": "24:00"}]})
    mon = ZoneMonitor(validate_site(data))
    known, other, bare = (_track(i, (100.0, 70.0, 50.0)) for i in (1, 2, 3))
    mon.identify(1, "RID-123")
    mon.identify(2, "RID-999")
    evs = _run(mon, [known, other, bare], 0.0, 6.0)
    by = {t.track_id: [e for _, e in evs if e.track is t] for t in (known, other, bare)}
    assert {e.allowed for e in by[1]} == {"survey"} and {e.severity for e in by[1]} == {"info"}
    for tid in (2, 3):
        assert {e.allowed for e in by[tid]} == {None} and "critical" in {e.severity for e in by[tid]}
    mon.on_removed([known])
    assert 1 not in mon.identities
