"""Escalation across a fusion restart: the history's open critical alerts resume, acknowledged ones do not."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from common.config import load_site, load_toml, validate_site
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget, run_synthetic
from services.fusion.acks import AckDesk
from services.fusion.engine import build_engine
from services.fusion.escalation import Escalations
from services.fusion.history import AlertHistory

DEMO = Path(__file__).resolve().parents[2] / "deploy" / "sites" / "demo.toml"
S = 1_000_000_000


def _site(renotify_s=4.0):
    """The demo site with the stadium's uav-loiter (critical after 5 s) re-notified every ``renotify_s``."""
    data = load_toml(DEMO)
    data["zones"][0]["rules"][1]["renotify_s"] = renotify_s
    return validate_site(data)


def _life(site, history, t0, seconds, seed, ack_first_critical=False):
    """One fusion 'process': engine from the history's ids, the ack desk (which resumes), a hovering UAV."""
    first_alert, first_track = history.next_ids()
    eng = build_engine(site, first_alert_id=first_alert, first_track_id=first_track)
    desk = AckDesk(site.site.name, history, eng)
    step = eng.step

    def step_and_store(now_ns):
        out = step(now_ns)
        for a in out.alerts:
            history.append(a)
            if ack_first_critical and a.severity == "critical" and a.event == "zone_dwell":
                eng.acknowledge(a.alert_id)
                history.record_ack(a.alert_id, "op", "", now_ns, f"r{a.alert_id}", 0)
        return out

    eng.step = step_and_store
    uav = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.zeros(3), t0)
    out = run_synthetic(eng, DetectionSynth(site, np.random.default_rng(seed)), [uav], t0, seconds, camera_fps=2.0,
                        radar_hz=1.0, tick_s=0.1)
    return out["alerts"], desk.resumed


def test_an_unacknowledged_critical_alert_goes_on_escalating_after_a_restart(tmp_path):
    site = _site()
    hist = AlertHistory(tmp_path / "h.db")
    t0 = time.time_ns() - 60 * S
    before, resumed0 = _life(site, hist, t0, 11.0, 1)
    dwell = [a for a in before if a.event == "zone_dwell"]
    assert resumed0 == [] and len(dwell) == 1 and dwell[0].severity == "critical"
    esc0 = [a.renotify for a in before if a.event == "escalate"]
    assert esc0 == [1]
    # restart: a new engine from the same history; the UAV is still there
    after, resumed = _life(site, hist, t0 + 13 * S, 9.0, 2)
    assert resumed == [dwell[0].alert_id]
    esc = [a for a in after if a.event == "escalate"]
    assert esc and all(a.about_alert_id == dwell[0].alert_id for a in esc)
    assert [a.renotify for a in esc] == list(range(2, 2 + len(esc)))  # the count carries on
    assert esc[0].track_id != dwell[0].track_id  # the new track took it over
    assert not [a for a in after if a.severity == "critical" and a.event in ("zone_dwell", "zone_enter")]


def test_an_acknowledged_alert_is_not_resumed_and_the_new_visit_alerts_afresh(tmp_path):
    site = _site()
    hist = AlertHistory(tmp_path / "h.db")
    t0 = time.time_ns() - 60 * S
    before, _ = _life(site, hist, t0, 11.0, 1, ack_first_critical=True)
    assert [a for a in before if a.event == "zone_dwell"] and not [a for a in before if a.event == "escalate"]
    after, resumed = _life(site, hist, t0 + 13 * S, 8.0, 2)
    assert resumed == [] and not [a for a in after if a.event == "escalate"]
    assert [a for a in after if a.event == "zone_dwell" and a.severity == "critical"]  # a new visit, a new alert


def test_resume_skips_what_cannot_continue():
    esc = Escalations(load_site(DEMO).zones)  # stadium uav-loiter: every 20 s, at most 20
    now = 1000 * S
    rows = [{"alert_id": 1, "zone": "stadium", "rule": "uav-loiter", "count": 3, "last_ns": now - 10 * S},
            {"alert_id": 2, "zone": "stadium", "rule": "uav-loiter", "count": 20, "last_ns": now - 10 * S},  # spent
            {"alert_id": 3, "zone": "stadium", "rule": "uav-loiter", "count": 0, "last_ns": now - 200 * S},  # old
            {"alert_id": 4, "zone": "gone", "rule": "uav-loiter", "count": 0, "last_ns": now},  # zone removed
            {"alert_id": 5, "zone": "stadium", "rule": "uav-inside", "count": 0, "last_ns": now}]  # a warning rule
    assert esc.resume(rows, now) == [1]
    e = esc.open[1]
    assert e.track_id is None and e.left == 17 and e.next_ns == now + 10 * S and esc.due(now + 60 * S) == []
    assert esc.waiting(now) == [e] and esc.waiting(now + 21 * S) == [] and not esc.open  # no track took it
