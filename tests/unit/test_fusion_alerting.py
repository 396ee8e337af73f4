"""What the track lists and alerts carry about a track's class (services.fusion.alerting)."""

from __future__ import annotations

import numpy as np
import pytest

from common.codec import decode, encode
from common.config import load_site
from common.messages import V1_CLASSES, TrackList
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget, run_synthetic
from services.fusion.alerting import scores_dict
from services.fusion.engine import build_engine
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


def test_scores_on_the_wire_leave_out_the_classes_not_scored():
    assert scores_dict(np.array([0.5, 0.3, 0.2, np.nan])) == {"helicopter": 0.5, "quadrotor": 0.3, "bird": 0.2}
    assert scores_dict(np.array([0.1, 0.1, 0.1, 0.7]))["airplane"] == pytest.approx(0.7)
    assert scores_dict(None) == {}
