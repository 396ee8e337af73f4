"""Fusion engine end to end on detections made from synthetic truth via the shared sensor models."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.config import load_site, load_toml, validate_site
from common.messages import V1_CLASSES
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget, run_synthetic
from services.fusion.engine import Rejected, build_engine
from tests.conftest import SITES

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def demo():
    return load_site(SITES / "demo.toml")


@pytest.fixture(scope="module")
def paper():
    return load_site(SITES / "paper.toml")


def two_targets():
    return [SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([3.0, 1.0, 0.0]), T0),
            SyntheticTarget(2, "helicopter", np.array([80.0, 90.0, 50.0]), np.array([-2.0, 0.0, 0.5]), T0)]


def nearest(targets, p, t_ns):
    d = [np.linalg.norm(np.asarray(p) - g.p_at(t_ns)) for g in targets]
    return targets[int(np.argmin(d))], float(min(d))


def test_demo_two_targets_tracked_labelled_and_located(demo):
    eng = build_engine(demo)
    targets = two_targets()
    out = run_synthetic(eng, DetectionSynth(demo, np.random.default_rng(3)), targets, T0, 4.0, tail_s=3.0)
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) == 2, [(a.track_id, a.label) for a in new]
    for a in new:
        tg, err = nearest(targets, a.p_enu_m, a.stamp_ns)
        assert a.label == tg.cls
        assert err < 2.0
        assert a.class_scores[tg.cls] == pytest.approx(0.9, abs=1e-6)  # max rule: the better sensor's score
        assert set(a.sensor_scores) <= set(a.sensors)
        assert any(s.endswith("radar") for s in a.sensors) and sum("cam" in s for s in a.sensors) >= 2
    # every confirmed track position over the run is near its target; ids never swap
    owner = {}
    for tl in out["tracks"]:
        for tr in tl.tracks:
            if tr.state != "confirmed":
                continue
            tg, err = nearest(targets, tr.p_enu_m, tr.stamp_ns)
            assert err < 3.0
            assert owner.setdefault(tr.track_id, tg.target_id) == tg.target_id
    assert len(owner) == 2
    # after the run both tracks go quiet and are announced lost
    lost = {a.track_id for a in out["alerts"] if a.event == "lost"}
    assert lost == {a.track_id for a in new}
    assert max(out["step_s"]) < 0.5


def test_triangulated_rmse_matches_pixel_noise_prediction(demo):
    """Positions from cameras alone (no radar): RMSE within 1.5x what pixel noise predicts."""
    eng = build_engine(demo)
    targets = [SyntheticTarget(1, "quadrotor", np.array([100.0, 80.0, 55.0]), np.array([0.0, 0.0, 0.0]), T0)]
    out = run_synthetic(eng, DetectionSynth(demo, np.random.default_rng(5)), targets, T0, 3.0, radar_ids=[])
    steps = [s for s in out["tracks"] if s.tracks]
    assert steps
    # the per-window triangulated points are what the tracker consumed; test those directly
    from services.fusion.data_association import pair_camera_rays
    from services.fusion.observations import camera_observations
    synth = DetectionSynth(demo, np.random.default_rng(6))
    errs, pred = [], []
    for k in range(200):
        t = T0 + k * 200_000_000
        obs = [o for c in synth.suite.cameras for o in camera_observations(synth.camera(c, t, targets), synth.suite)]
        groups = pair_camera_rays(obs, demo.fusion.ray_gate_m)
        assert len(groups) == 1
        errs.append(groups[0].tri.p_enu_m - targets[0].p_at(t))
        pred.append(np.trace(groups[0].tri.cov_enu_m2))
    rmse = np.sqrt(np.mean(np.sum(np.square(errs), axis=1)))
    predicted = np.sqrt(np.mean(pred))
    assert rmse <= 1.5 * predicted, (rmse, predicted)
    assert rmse >= 0.5 * predicted, (rmse, predicted)  # the covariance is not wildly pessimistic either


def test_single_camera_long_range_still_identifies(paper):
    """Paper Table 3: radar fails at long range; the camera alone still raises its class."""
    eng = build_engine(paper)
    tg = [SyntheticTarget(1, "helicopter", np.array([0.5, 8.0, 4.5]), np.zeros(3), T0)]
    out = run_synthetic(eng, DetectionSynth(paper, np.random.default_rng(1), camera_score=0.86), tg, T0, 2.0,
                        radar_ids=[], camera_fps=10)
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) == 1
    a = new[0]
    assert a.label == "helicopter" and a.class_scores["helicopter"] == pytest.approx(0.86)
    assert a.sensors == ["cam0"] and a.p_enu_m is None
    # the ray points at the target
    o, d = np.array(a.ray_origin_enu_m), np.array(a.ray_dir_enu)
    rel = tg[0].p0_enu_m - o
    assert np.linalg.norm(rel - (rel @ d) * d) < 0.1


def test_camera_dark_radar_alone_identifies(paper):
    """Paper Table 2: the camera fails in poor light; the radar alone carries the decision."""
    eng = build_engine(paper)
    tg = [SyntheticTarget(1, "quadrotor", np.array([-3.7, 3.1, 2.1]), np.zeros(3), T0)]
    out = run_synthetic(eng, DetectionSynth(paper, np.random.default_rng(2), radar_score=0.9, range_std_m=0.1),
                        tg, T0, 2.0,
                        camera_ids=[], radar_hz=5)
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) == 1 and new[0].label == "quadrotor" and new[0].sensors == ["rad0"]
    assert np.linalg.norm(np.array(new[0].p_enu_m) - tg[0].p0_enu_m) < 0.5


def test_radar_camera_projection_pairs_reported(paper):
    """Paper Table 1: the detection pixel and the radar position projected into the image."""
    eng = build_engine(paper)
    tg = [SyntheticTarget(1, "helicopter", np.array([2.5, 3.3, 2.9]), np.zeros(3), T0)]
    synth = DetectionSynth(paper, np.random.default_rng(4), camera_score=0.96, radar_score=0.91,
                           range_std_m=0.05, angle_std_rad=0.01)
    out = run_synthetic(eng, synth, tg, T0, 2.0, camera_fps=10, radar_hz=5)
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) == 1
    a = new[0]
    assert a.class_scores["helicopter"] == pytest.approx(0.96) and set(a.sensors) == {"cam0", "rad0"}
    u, v, up, vp = a.image_pairs["cam0"]
    truth_uv, _ = synth.suite.cameras["cam0"].project(tg[0].p0_enu_m[None])
    assert np.hypot(u - truth_uv[0, 0], v - truth_uv[0, 1]) < 10
    assert 0 < np.hypot(u - up, v - vp) < 60  # radar noise at ~5 m maps to tens of pixels at 120 deg FOV


def test_offline_sensor_marks_alerts_degraded(demo):
    eng = build_engine(demo)
    eng.set_online("east-radar", False)
    eng.set_online("north-cam1", False)
    targets = two_targets()[:1]
    out = run_synthetic(eng, DetectionSynth(demo, np.random.default_rng(7)), targets, T0, 2.0,
                        camera_ids=["west-cam1", "east-cam1"], radar_ids=["west-radar"])
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) == 1
    assert new[0].degraded == ["east-radar", "north-cam1"]
    assert "east-radar" not in eng.expected(T0)


def test_rejections_and_late_messages_are_counted(demo):
    eng = build_engine(demo)
    synth = DetectionSynth(demo, np.random.default_rng(8))
    msg = synth.camera("west-cam1", T0, two_targets())
    with pytest.raises(Rejected) as e:
        eng.admit_camera(msg.model_copy(update={"camera_id": "nope"}), T0)
    assert e.value.reason == "unknown_sensor"
    with pytest.raises(Rejected) as e:
        eng.admit_camera(msg.model_copy(update={"rooftop": "east"}), T0)
    assert e.value.reason == "rooftop_mismatch"
    with pytest.raises(Rejected) as e:
        eng.admit_camera(msg, T0 - 10 * 10**9)
    assert e.value.reason == "future_stamp"
    with pytest.raises(Rejected) as e:
        eng.admit_radar(synth.radar("west-radar", T0, []).model_copy(update={"radar_id": "west-cam1"}), T0)
    assert e.value.reason == "unknown_sensor"
    assert eng.admit_camera(msg, T0 + 10**7)
    eng.step(T0 + 2 * 10**9)  # allowance passed: the window is released
    late = synth.camera("west-cam1", T0 + 10**8, two_targets())
    assert eng.admit_camera(late, T0 + 2 * 10**9) is False
    assert eng.aligner.late["west-cam1"] == 1 and eng.rejected["late"] == 1


def test_sensor_with_clock_ahead_is_flagged_refused_and_not_waited_for(demo):
    eng = build_engine(demo)
    synth = DetectionSynth(demo, np.random.default_rng(8))
    tg = two_targets()[:1]
    refused = 0
    for k in range(10):
        t = T0 + k * 200_000_000
        assert eng.admit_camera(synth.camera("west-cam1", t, tg), t + 30_000_000)
        try:  # east-cam1's clock runs 1.2 s ahead: inside max_future_s, yet wrong
            eng.admit_camera(synth.camera("east-cam1", t + 1_200_000_000, tg), t + 30_000_000)
        except Rejected as e:
            assert e.reason == "clock_ahead"
            refused += 1
    assert refused == 10
    assert "east-cam1" in eng.skewed() and "west-cam1" not in eng.skewed()
    assert eng.expected(T0 + 2 * 10**9) == {"west-cam1"}


def test_uninformative_scores_count_for_position_not_class(paper):
    """The radar's flat 'uninformative' scores (below its micro-Doppler gate) carry no class."""
    eng = build_engine(paper)
    tg = [SyntheticTarget(1, "quadrotor", np.array([-0.5, 3.0, 1.5]), np.zeros(3), T0)]
    informative = DetectionSynth(paper, np.random.default_rng(3), radar_score=0.9, range_std_m=0.05)
    flat = DetectionSynth(paper, np.random.default_rng(4), radar_score=1 / 3, range_std_m=0.05)
    alerts = []
    for k in range(30):
        t = T0 + k * 200_000_000
        eng.admit_radar((informative if k % 2 == 0 else flat).radar("rad0", t, tg), t + 10_000_000)
        alerts += eng.step(t + 20_000_000).alerts
    assert alerts and all(a.class_scores["quadrotor"] == pytest.approx(0.9) for a in alerts)
    assert eng.tracker.tracks[0].hits >= 25  # the flat dwells still updated the position


def test_label_changes_only_on_sustained_evidence(paper):
    eng = build_engine(paper)
    tg = [SyntheticTarget(1, "helicopter", np.array([0.5, 4.0, 2.5]), np.zeros(3), T0)]
    synth = DetectionSynth(paper, np.random.default_rng(9), camera_score=0.9)
    labels = []

    def feed(t, cls):
        tg[0].cls = cls
        eng.admit_camera(synth.camera("cam0", t, tg), t)
        out = eng.step(t + 1)
        labels.extend((a.event, a.label) for a in out.alerts)

    t = T0
    for _ in range(10):
        feed(t, "helicopter")
        t += 100_000_000
    feed(t, "bird")  # one contrary frame: no change
    t += 100_000_000
    for _ in range(3):
        feed(t, "helicopter")
        t += 100_000_000
    tr = eng.tracker.tracks[0]
    assert tr.belief.label == "helicopter"
    for _ in range(20):  # sustained contrary evidence: the label changes, once
        feed(t, "quadrotor")
        t += 100_000_000
    assert tr.belief.label == "quadrotor"
    changes = [lb for ev, lb in labels if ev == "update"]
    assert "quadrotor" in changes and "bird" not in changes
    assert labels[0] == ("new", "helicopter")


@pytest.mark.parametrize("rule", ["mean", "min", "product", "recall", "accuracy"])
def test_rules_and_weight_tables(paper, tmp_path, rule):
    table = {"recall": {"camera": {"helicopter": 0.9, "quadrotor": 0.8, "bird": 0.7},
                        "radar": {"helicopter": 0.6, "quadrotor": 0.9, "bird": 0.5}},
             "precision": {"camera": {"helicopter": 0.95, "quadrotor": 0.85, "bird": 0.6},
                           "radar": {"helicopter": 0.7, "quadrotor": 0.8, "bird": 0.4}}}
    (tmp_path / "tables.json").write_text(json.dumps(table))
    data = load_toml(SITES / "paper.toml")
    data["fusion"].update(rule=rule, recall_table="tables.json", precision_table="tables.json")
    site = validate_site(data)
    eng = build_engine(site, site_dir=tmp_path)
    tg = [SyntheticTarget(1, "helicopter", np.array([0.5, 4.0, 2.5]), np.zeros(3), T0)]
    out = run_synthetic(eng, DetectionSynth(paper, np.random.default_rng(1), camera_score=0.8, radar_score=0.7),
                        tg, T0, 1.5, camera_fps=10, radar_hz=5)
    a = [a for a in out["alerts"] if a.event in ("new", "update")][-1]
    cam, rad = np.array([a.sensor_scores["cam0"][c] for c in V1_CLASSES]), np.array(
        [a.sensor_scores["rad0"][c] for c in V1_CLASSES])
    w = {k: {kind: np.array([table[k][kind][c] for c in V1_CLASSES]) for kind in ("camera", "radar")}
         for k in ("recall", "precision")}
    expect = {"mean": (cam + rad) / 2, "min": np.minimum(cam, rad), "product": cam * rad,
              "recall": cam * w["recall"]["camera"] + rad * w["recall"]["radar"],
              "accuracy": cam * w["precision"]["camera"] + rad * w["precision"]["radar"]}[rule]
    got = np.array([a.class_scores[c] for c in V1_CLASSES])
    np.testing.assert_allclose(got, np.clip(expect, 0, 1), atol=1e-9)
    assert a.rule == rule and "airplane" not in a.class_scores  # no sensor scores it


def test_per_kind_weight_files(tmp_path):
    from services.fusion.classification import load_weight_table

    (tmp_path / "radar.json").write_text(json.dumps({"recall": {"helicopter": 0.98, "quadrotor": 0.99, "bird": 1.0},
                                                     "precision": {"helicopter": 0.9, "quadrotor": 1.0, "bird": 0.97},
                                                     "source": "radar evaluation"}))
    (tmp_path / "cam.json").write_text(json.dumps({"recall": {"helicopter": 0.8, "quadrotor": 0.7, "bird": 0.6},
                                                   "precision": {"helicopter": 0.5, "quadrotor": 0.6, "bird": 0.7}}))
    t = load_weight_table("camera=cam.json, radar=radar.json", "precision", tmp_path)
    np.testing.assert_allclose(t.row("rad0", "radar"), [0.9, 1.0, 0.97, np.nan])  # airplane: not weighed
    np.testing.assert_allclose(t.row("cam0", "camera"), [0.5, 0.6, 0.7, np.nan])
    with pytest.raises(ValueError):
        load_weight_table("radar.json", "recall", tmp_path)  # whose table is it?


def test_rule_needing_a_table_without_one_is_refused(paper):
    data = load_toml(SITES / "paper.toml")
    data["fusion"]["rule"] = "recall"
    with pytest.raises(ValueError):
        build_engine(validate_site(data))


def test_a_sensor_far_over_its_rate_is_capped_per_window_counted_and_the_rest_fused(demo):
    """west-cam1 (configured 5 fps) floods at 200 fps: fusion keeps 2 per 0.2 s window, counts the rest."""
    from common.codec import decode_fast, encode
    from common.messages import CameraDetections

    eng = build_engine(demo)
    synth = DetectionSynth(demo, np.random.default_rng(11))
    tg = two_targets()
    cap = eng.aligner.max_per_window["west-cam1"]
    assert cap == 2 and eng.aligner.max_per_window["west-radar"] == 1
    sent = 0
    for k in range(200):  # 1 s at 200 fps; codec views, as the service books them
        t = T0 + k * 5_000_000
        msg = synth.camera("west-cam1", t, tg).model_copy(update={"seq": k})
        assert eng.admit_camera(decode_fast(encode(msg), CameraDetections), t + 1_000_000)
        sent += 1
        if k % 40 == 0:  # east-cam1 at its own 5 fps
            eng.admit_camera(synth.camera("east-cam1", t, tg).model_copy(update={"seq": k // 40}), t + 1_000_000)
    out = eng.step(T0 + 3 * 10**9)
    al = eng.aligner
    assert out.windows == 5
    assert al.released["west-cam1"] == 5 * cap and al.over_rate["west-cam1"] == sent - 5 * cap
    assert al.over_rate["east-cam1"] == 0 and al.released["east-cam1"] == 5
    assert al.accepted["west-cam1"] == al.released["west-cam1"] + al.over_rate["west-cam1"]
    assert eng.tracker.tracks  # the capped messages were fused into tracks (newest kept: test_fusion_parts)
    assert eng.seq_gaps == {}


def test_sequence_gaps_are_counted_per_sensor(demo):
    eng = build_engine(demo)
    synth = DetectionSynth(demo, np.random.default_rng(12))
    for k, seq in enumerate([0, 1, 2, 5, 6, 6, 9, 0, 1, 4]):  # 2 + 2 missing, a repeat, a restart, 2 more
        t = T0 + k * 200_000_000
        eng.admit_camera(synth.camera("west-cam1", t, []).model_copy(update={"seq": seq}), t + 1_000_000)
    assert eng.seq_gaps == {"west-cam1": 6}


def test_a_sensor_whose_token_came_up_is_expected_before_its_first_message_for_offline_after_s(demo):
    """Its first message is on its way: windows wait for it (not closed early and its message late),
    but no longer than ``offline_after_s`` after the token came up."""
    eng = build_engine(demo)
    eng.set_online("north-cam1", True, T0)
    synth = DetectionSynth(demo, np.random.default_rng(8))
    eng.admit_camera(synth.camera("west-cam1", T0, two_targets()), T0 + 10**7)
    assert eng.expected(T0 + 10**8) == {"west-cam1", "north-cam1"}
    quiet_ns = int(demo.fusion.offline_after_s * 1e9)
    assert eng.expected(T0 + quiet_ns + 1) == {"west-cam1"}  # heard 10 ms after T0
    eng.set_online("north-cam1", False)
    assert "north-cam1" not in eng.expected(T0 + 10**8)
