"""What the track lists and alerts carry about a track's class (services.fusion.alerting)."""

from __future__ import annotations

import numpy as np
import pytest

from common.codec import decode, encode
from common.config import AlertSettings, load_site
from common.messages import CLASSES, V1_CLASSES, Alert, TrackList
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget, run_synthetic
from services.fusion.alerting import AlertPolicy, scores_dict
from services.fusion.classification import ClassBelief
from services.fusion.engine import build_engine
from services.fusion.observations import SensorSuite
from services.fusion.track import CONFIRMED, Track
from tests.conftest import SITES

T0 = 1_700_000_000_000_000_000


@pytest.mark.parametrize("mode", ["bayes", "ema"])
def test_track_lists_and_alerts_carry_the_belief_beside_the_window_scores(mode):
    site = load_site(SITES / "demo.toml")
    fusion = site.fusion.model_copy(update={"classification": site.fusion.classification.model_copy(
        update={"belief": mode})})
    eng = build_engine(site.model_copy(update={"fusion": fusion}))
    targets = [SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([3.0, 1.0, 0.0]), T0)]
    # weak, consistent evidence: every sensor gives the quadrotor 0.6
    synth = DetectionSynth(site, np.random.default_rng(3), camera_score=0.6, radar_score=0.6)
    out = run_synthetic(eng, synth, targets, T0, 4.0, tail_s=0.0)
    confirmed = [t for tl in out["tracks"] for t in tl.tracks if t.state == "confirmed"]
    assert confirmed
    for t in confirmed:
        assert t.class_scores["quadrotor"] == pytest.approx(0.6, abs=1e-6)  # the window's rule output
        assert set(t.belief) == set(V1_CLASSES)  # no sensor scored airplane: no belief for it
    last = confirmed[-1]
    if mode == "bayes":  # the belief accumulates what the windows said
        assert last.belief["quadrotor"] > 0.95 and last.label == "quadrotor"
    else:  # the moving average stays at the windows' score
        assert last.belief["quadrotor"] == pytest.approx(0.6, abs=1e-6)
    tr = eng.tracker.tracks[0]
    np.testing.assert_allclose([eng.track_list(T0).tracks[0].belief[c] for c in V1_CLASSES], tr.belief.belief[:3])
    updates = [a for a in out["alerts"] if a.event != "lost"]
    assert updates and all(a.confidence == pytest.approx(a.belief[a.label]) for a in updates)
    # on the wire and back
    tl = out["tracks"][-1]
    assert decode(encode(tl), TrackList) == tl


def test_a_track_with_no_class_yet_has_an_empty_belief():
    site = load_site(SITES / "demo.toml")
    eng = build_engine(site)
    targets = [SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.zeros(3), T0)]
    synth = DetectionSynth(site, np.random.default_rng(4), camera_score=None, radar_score=None)
    out = run_synthetic(eng, synth, targets, T0, 2.0, tail_s=0.0)
    tracks = [t for tl in out["tracks"] for t in tl.tracks]
    assert tracks and all(t.belief == {} and t.label == "unknown" for t in tracks)


# -- airplanes: tracks to show, not alerts to raise (fusion.alerts.track_only_labels) ---------

def _airplane_run(site, seed=5):
    eng = build_engine(site)
    targets = [SyntheticTarget(1, "airplane", np.array([100.0, 70.0, 60.0]), np.array([3.0, 1.0, 0.0]), T0)]
    synth = DetectionSynth(site, np.random.default_rng(seed), camera_score=0.9, radar_score=0.85,
                           camera_classes=CLASSES)  # 4-class cameras; the radar knows no airplanes
    return run_synthetic(eng, synth, targets, T0, 4.0, tail_s=0.0)


def test_an_airplane_is_a_track_to_show_and_no_alert_by_default():
    site = load_site(SITES / "demo.toml")
    assert site.fusion.alerts.track_only_labels == ("airplane",)
    out = _airplane_run(site)
    confirmed = [t for tl in out["tracks"] for t in tl.tracks if t.state == "confirmed"]
    assert confirmed and confirmed[-1].label == "airplane" and confirmed[-1].belief["airplane"] > 0.9
    assert out["alerts"] == []
    # a site that wants airplane alerts says so
    loud = site.model_copy(update={"fusion": site.fusion.model_copy(
        update={"alerts": AlertSettings(track_only_labels=())})})
    alerts = _airplane_run(loud)["alerts"]
    assert alerts and alerts[0].event == "new" and alerts[0].label == "airplane"
    assert decode(encode(alerts[0]), Alert) == alerts[0]


def _track(label: str, alerted: bool, last_label: str) -> Track:
    b = ClassBelief()
    b.label = label
    b.belief = np.array([0.0, 0.0, 0.1, 0.9]) if label == "airplane" else np.array([0.05, 0.9, 0.05, 0.0])
    b.known = np.array([True, True, True, label == "airplane"])
    return Track(track_id=7, x=np.array([10.0, 20.0, 30.0, 0, 0, 0]), P=np.eye(6), stamp_ns=T0, first_ns=T0,
                 belief=b, state=CONFIRMED, ranged=True, alerted=alerted, last_alert_label=last_label,
                 newest_measurement_ns=T0 + 10 * 10**9, last_alert_ns=T0)


def test_a_track_turning_airplane_says_so_once_then_stays_quiet():
    site = load_site(SITES / "demo.toml")
    policy = AlertPolicy(site.site.name, site.fusion, SensorSuite(site))
    # an alerted quadrotor turns airplane: one update carries the label change
    tr = _track("airplane", alerted=True, last_label="quadrotor")
    (a,) = policy.on_window([tr], {7}, set(), T0)
    assert a.event == "update" and a.label == "airplane" and a.belief["airplane"] == pytest.approx(0.9)
    # then no periodic updates, however long it is seen
    tr.newest_measurement_ns += 60 * 10**9
    assert policy.on_window([tr], {7}, set(), T0) == []
    # it is still closed with "lost" when dropped
    assert [x.event for x in policy.on_removed([tr], set(), T0)] == ["lost"]
    # a quadrotor that was never alerted raises "new" (not quiet); an unalerted airplane does not
    assert [x.event for x in policy.on_window([_track("quadrotor", False, "unknown")], {7}, set(), T0)] == ["new"]
    assert policy.on_window([_track("airplane", False, "unknown")], {7}, set(), T0) == []


def test_scores_on_the_wire_leave_out_the_classes_not_scored():
    assert scores_dict(np.array([0.5, 0.3, 0.2, np.nan])) == {"helicopter": 0.5, "quadrotor": 0.3, "bird": 0.2}
    assert scores_dict(np.array([0.1, 0.1, 0.1, 0.7]))["airplane"] == pytest.approx(0.7)
    assert scores_dict(None) == {}
    tr = _track("quadrotor", True, "quadrotor")
    assert "airplane" not in AlertPolicy("demo", load_site(SITES / "demo.toml").fusion,
                                         SensorSuite(load_site(SITES / "demo.toml")))._alert(tr, "update", set(), T0).belief
