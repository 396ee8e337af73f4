"""Fusion building blocks: time alignment, Kalman filter, assignment, data association, history."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.config import load_site
from common.messages import Alert
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from services.fusion import kalman
from services.fusion.alignment import TimeAligner
from services.fusion.assignment import chi2_gate, gate_probability, gated_assignment
from services.fusion.classification import ClassBelief
from services.fusion.data_association import (
    associate_radar_camera,
    class_distance,
    class_distance_matrix,
    pair_camera_rays,
    ray_miss_matrix,
)
from services.fusion.history import AlertHistory, parse_history_parameters
from services.fusion.observations import camera_observations, radar_observations, scores_vector
from tests.conftest import SITES

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


# -- time alignment -----------------------------------------------------------------------
def test_window_waits_for_every_expected_sensor_then_releases_in_stamp_order():
    al = TimeAligner(0.1, 0.5)
    al.add("a", T0 + 60 * MS, "a2")
    al.add("a", T0 + 10 * MS, "a1")  # arrives out of order (no period learnt from it)
    al.add("b", T0 + 30 * MS, "b1")
    assert al.release(T0 + 120 * MS, {"a", "b"}) == []  # nobody past the window's end yet
    al.add("a", T0 + 110 * MS, "a3")
    assert al.release(T0 + 120 * MS, {"a", "b"}) == []  # b still owes
    al.add("b", T0 + 130 * MS, "b2")
    (w,) = al.release(T0 + 140 * MS, {"a", "b"})
    assert [p for _, _, p in w.items] == ["a1", "b1", "a2"]
    assert (w.start_ns, w.end_ns) == (T0, T0 + 100 * MS)


def test_window_closes_once_each_sensor_next_frame_falls_after_it():
    """With known frame periods, fusion need not wait for the next frame to arrive."""
    al = TimeAligner(0.1, 0.5)
    for k in range(3):  # a: 5 Hz, b: 4 Hz, both learnt
        al.add("a", T0 + k * 200 * MS, f"a{k}")
        al.add("b", T0 + k * 250 * MS, f"b{k}")
    ready = al.release(T0 + 510 * MS, {"a", "b"})
    # a's next frame (600 ms) is past 500 ms and b's (750) too: [400, 500) closes without waiting
    assert [w.end_ns - T0 for w in ready] == [100 * MS, 300 * MS, 500 * MS]
    al.add("a", T0 + 600 * MS, "a3")
    assert [w.end_ns - T0 for w in al.release(T0 + 610 * MS, {"a", "b"})] == [600 * MS]
    al.add("a", T0 + 790 * MS, "a4")
    # b's next dwell (due ~750 ms; only 0.75 of a period is trusted) may still land in [600, 700)
    assert al.release(T0 + 800 * MS, {"a", "b"}) == []
    al.add("b", T0 + 750 * MS, "b3")
    assert [w.end_ns - T0 for w in al.release(T0 + 800 * MS, {"a", "b"})] == [700 * MS, 800 * MS]


def test_silent_sensor_cannot_hold_a_window_past_the_allowance_and_late_is_counted():
    al = TimeAligner(0.1, 0.3)
    al.add("a", T0 + 50 * MS, "x")
    assert al.release(T0 + 390 * MS, {"a", "b"}) == []
    (w,) = al.release(T0 + 400 * MS, {"a", "b"})
    assert len(w.items) == 1
    assert al.add("b", T0 + 90 * MS, "late") is False
    assert al.late["b"] == 1 and al.pending() == 0
    assert al.add("b", T0 + 100 * MS, "on time") is True


# -- Kalman ---------------------------------------------------------------------------------
def test_cv_filter_converges_on_points_and_predicts_with_growing_uncertainty():
    rng = np.random.default_rng(0)
    x, P = np.zeros(6), np.diag([100.0] * 3 + [25.0] * 3)
    v = np.array([3.0, -1.0, 0.5])
    for k in range(1, 50):
        x, P = kalman.predict(x, P, 0.1, 1.0)
        z = v * 0.1 * k + rng.normal(0, 0.3, 3)
        x, P = kalman.update(x, P, z, kalman.H_POS, 0.09 * np.eye(3))
    assert np.allclose(x[3:], v, atol=0.5)
    _, P2 = kalman.predict(x, P, 1.0, 1.0)
    assert np.all(np.diag(P2) > np.diag(P))


def test_bearing_update_constrains_across_the_ray_not_along_it():
    o = np.zeros(3)
    p = np.array([0.0, 50.0, 10.0])
    d = p / np.linalg.norm(p)
    x = np.concatenate([p + [1.0, 0.0, 0.0], np.zeros(3)])  # 1 m to the side of the ray
    P = np.diag([25.0] * 3 + [1.0] * 3)
    z, H, R = kalman.ray_measurement(x, o, d, 1e-3)
    x2, P2 = kalman.update(x, P, z, H, R)
    rel = x2[:3] - o
    assert np.linalg.norm(rel - (rel @ d) * d) < 0.05  # pulled onto the ray
    assert abs(rel @ d - (x[:3] - o) @ d) < 0.1  # range untouched
    assert d @ P2[:3, :3] @ d == pytest.approx(d @ P[:3, :3] @ d, rel=0.05)


# -- assignment ------------------------------------------------------------------------------
def test_gated_assignment_respects_gate_and_minimises_cost():
    cost = np.array([[1.0, 2.0, 50.0], [1.5, 10.0, 60.0]])
    m, ur, uc = gated_assignment(cost, 5.0)
    assert sorted(m) == [(0, 1), (1, 0)] and ur == [] and uc == [2]
    m, ur, uc = gated_assignment(np.full((2, 2), np.inf), 5.0)
    assert m == [] and ur == [0, 1]
    assert chi2_gate(gate_probability(13.8, 2), 2) == pytest.approx(13.8)


# -- data association ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demo():
    return load_site(SITES / "demo.toml")


def test_ray_miss_matrix_is_zero_for_rays_through_one_point():
    p = np.array([10.0, 20.0, 5.0])
    oa, ob = np.zeros(3), np.array([30.0, 0.0, 0.0])
    Da = np.array([(p - oa) / np.linalg.norm(p - oa), [0.0, 1.0, 0.0]])
    Db = np.array([(p - ob) / np.linalg.norm(p - ob)])
    miss = ray_miss_matrix(oa, Da, ob, Db)
    assert miss[0, 0] == pytest.approx(0.0, abs=1e-9) and miss[1, 0] > 1.0


def test_camera_pairing_groups_three_targets_across_rooftops(demo):
    targets = [SyntheticTarget(i, c, np.array(p, float), np.zeros(3), T0) for i, (c, p) in enumerate(
        [("quadrotor", [100, 70, 60]), ("helicopter", [80, 90, 50]), ("bird", [120, 60, 45])], 1)]
    synth = DetectionSynth(demo, np.random.default_rng(2))
    obs = [o for c in synth.suite.cameras for o in camera_observations(synth.camera(c, T0, targets), synth.suite)]
    groups = pair_camera_rays(obs, demo.fusion.ray_gate_m)
    assert len(groups) == 3
    for g in groups:
        ids = {obs[i].camera_track_id for i in g.members}
        assert len(ids) == 1  # every member is the same target
        tg = targets[ids.pop() - 1]
        assert np.linalg.norm(g.tri.p_enu_m - tg.p0_enu_m) < 1.0
        assert len({obs[i].rooftop for i in g.members}) >= 2


def test_camera_pairing_refuses_inconsistent_classes(demo):
    tg = [SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.zeros(3), T0)]
    synth = DetectionSynth(demo, np.random.default_rng(3), camera_score=0.95)
    west = camera_observations(synth.camera("west-cam1", T0, tg), synth.suite)
    tg[0].cls = "bird"
    east = camera_observations(synth.camera("east-cam1", T0, tg), synth.suite)
    assert pair_camera_rays(west + east, demo.fusion.ray_gate_m) == []
    tg[0].cls = "quadrotor"
    east = camera_observations(synth.camera("east-cam1", T0, tg), synth.suite)
    assert len(pair_camera_rays(west + east, demo.fusion.ray_gate_m)) == 1


def test_radar_camera_association_by_pixel_mahalanobis(demo):
    targets = [SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.zeros(3), T0),
               SyntheticTarget(2, "helicopter", np.array([80.0, 90.0, 50.0]), np.zeros(3), T0)]
    synth = DetectionSynth(demo, np.random.default_rng(4), angle_std_rad=0.005)
    cams = camera_observations(synth.camera("west-cam1", T0, targets), synth.suite)
    rads = radar_observations(synth.radar("west-radar", T0, targets))
    matches = associate_radar_camera(rads, cams, synth.suite.cameras, demo.fusion.pixel_gate_chi2)
    assert len(matches) == 2
    for m in matches:
        assert cams[m.camera_index].camera_track_id == 1 + int(
            np.argmin([np.linalg.norm(rads[m.radar_index].p_enu_m - t.p0_enu_m) for t in targets]))
        assert m.d2 <= demo.fusion.pixel_gate_chi2 and np.linalg.norm(m.offset_px) > 0
    # a radar point far from any camera detection is not matched
    far = radar_observations(synth.radar("west-radar", T0, [SyntheticTarget(3, "bird", np.array(
        [140.0, 120.0, 40.0]), np.zeros(3), T0)]))
    assert associate_radar_camera(far, cams, synth.suite.cameras, demo.fusion.pixel_gate_chi2) == []


# -- belief --------------------------------------------------------------------------------------
def test_belief_starts_unknown_below_min_confidence():
    b = ClassBelief(min_confidence=0.5)
    b.update(np.array([0.4, 0.3, 0.3, np.nan]), T0)  # no sensor scored airplane
    assert b.label == "unknown" and b.confidence == 0.0
    assert b.update(np.array([0.9, 0.05, 0.05, np.nan]), T0 + 1_000_000_000) and b.label == "helicopter"


# -- history -------------------------------------------------------------------------------------
def _alert(i, label, t):
    return Alert(site="demo", alert_id=i, track_id=10 + i, event="new", stamp_ns=t, published_ns=t + 5,
                 label=label, confidence=0.9, class_scores={"helicopter": 0.9, "quadrotor": 0.05, "bird": 0.05},
                 rule="max", sensors=["west-cam1"])


def test_history_survives_reopen_and_filters(tmp_path):
    db = tmp_path / "h.sqlite"
    h = AlertHistory(db)
    assert h.next_ids() == (1, 1)
    for i, lb in enumerate(["helicopter", "quadrotor", "helicopter"], 1):
        h.append(_alert(i, lb, T0 + i * 1000))
    h.close()
    h = AlertHistory(db)
    assert h.next_ids() == (4, 14)
    assert len(h.query(label="helicopter")) == 2
    assert len(h.query(since_ns=T0 + 2005)) == 2 and len(h.query(until_ns=T0 + 2005)) == 1
    with pytest.raises(sqlite3.IntegrityError):
        h.append(_alert(2, "bird", T0))  # ids are unique
    assert parse_history_parameters("since_ns=5;label=bird") == {"since_ns": 5, "label": "bird"}
    for bad in ("since_ns=x", "label=cat", "colour=red"):
        with pytest.raises(ValueError):
            parse_history_parameters(bad)


def test_over_rate_keeps_the_newest_per_sensor_and_window_and_the_books_balance():
    from services.fusion.alignment import max_per_window

    assert max_per_window(5.0, 0.2) == 2 and max_per_window(1.5, 0.2) == 1 and max_per_window(10.0, 0.2) == 3
    al = TimeAligner(0.1, 0.3, {"a": 2, "b": 1})
    order = [40, 10, 70, 20, 90, 60]  # six messages of a in [0, 100) ms, out of order
    for t in order:
        assert al.add("a", T0 + t * MS, f"a{t}") is True  # booked, not late
    for t in (30, 5):
        al.add("b", T0 + t * MS, f"b{t}")  # b's second, older one is the one not kept
    al.add("c", T0 + 50 * MS, "c50")  # no limit for c
    al.add("c", T0 + 55 * MS, "c55")
    assert al.over_rate == {"a": 4, "b": 1} and al.pending() == 5
    (w,) = al.release(T0 + 400 * MS, {"a", "b", "c"})
    assert [p for _, _, p in w.items] == ["b30", "c50", "c55", "a70", "a90"]
    assert al.released == {"a": 2, "b": 1, "c": 2}
    for s in ("a", "b", "c"):
        assert al.accepted[s] == al.released[s] + al.over_rate[s]
    al.add("a", T0 + 150 * MS, "next window")  # a new window has its own allowance
    assert al.pending() == 1 and al.over_rate["a"] == 4


def test_window_conversion_matches_per_message_conversion():
    from services.fusion.observations import camera_observations_many

    site = load_site(SITES / "demo.toml")
    synth = DetectionSynth(site, np.random.default_rng(4))
    targets = [SyntheticTarget(1, "quadrotor", np.array([100.0, 80.0, 55.0]), np.zeros(3), T0),
               SyntheticTarget(2, "bird", np.array([90.0, 70.0, 45.0]), np.zeros(3), T0)]
    msgs = [synth.camera(c, T0 + k * 50 * MS, targets) for k in range(3) for c in synth.suite.cameras]
    one_by_one = [o for m in msgs for o in camera_observations(m, synth.suite)]
    batched = camera_observations_many(msgs, synth.suite)
    assert len(batched) == len(one_by_one) > 0
    key = lambda o: (o.sensor_id, o.stamp_ns, tuple(o.uv_px))
    for a, b in zip(sorted(batched, key=key), sorted(one_by_one, key=key)):
        np.testing.assert_allclose(a.dir_enu, b.dir_enu, atol=1e-12)
        np.testing.assert_allclose(a.bbox_px, b.bbox_px)
        np.testing.assert_allclose(a.origin_enu_m, b.origin_enu_m)
        assert (a.sensor_id, a.stamp_ns, a.camera_track_id, a.det_score) == (b.sensor_id, b.stamp_ns,
                                                                              b.camera_track_id, b.det_score)


# -- class scores a sensor cannot give (NaN) -----------------------------------------------------
def test_scores_vector_reads_an_absent_class_as_not_scored_and_v1_as_the_v1_contract_said():
    nan = np.nan
    v2 = scores_vector({"helicopter": 0.2, "quadrotor": 0.7, "bird": 0.1})
    np.testing.assert_array_equal(v2, [0.2, 0.7, 0.1, nan])  # the radar: no airplane key
    np.testing.assert_array_equal(scores_vector({"quadrotor": 0.7, "airplane": 0.3}), [nan, 0.7, nan, 0.3])
    v1 = scores_vector({"quadrotor": 0.7, "bird": 0.3}, schema_version=1)
    np.testing.assert_array_equal(v1, [0.0, 0.7, 0.3, nan])  # v1: an absent v1 class scored 0
    assert scores_vector({}) is None
    assert scores_vector({c: 1 / 3 for c in ("helicopter", "quadrotor", "bird")}) is None  # flat over what it scores
    assert scores_vector({"airplane": 0.9}) is None  # one class alone says nothing relative


def test_class_distance_compares_the_classes_both_score():
    nan = np.nan
    a, b = np.array([0.6, 0.3, 0.1, nan]), np.array([0.1, 0.1, 0.1, 0.7])
    # on the three both score, each renormalised: (0.6, 0.3, 0.1) against (1/3, 1/3, 1/3)
    assert class_distance(a, b) == pytest.approx(0.5 * (abs(0.6 - 1 / 3) + abs(0.3 - 1 / 3) + abs(0.1 - 1 / 3)))
    three = class_distance(np.array([0.6, 0.3, 0.1]), np.array([0.2, 0.7, 0.1]))
    assert class_distance(a, np.array([0.2, 0.7, 0.1, nan])) == three
    assert class_distance(a, None) == 0.0


_score_rows = st.lists(st.one_of(st.none(), st.lists(st.one_of(st.floats(0, 1), st.just(np.nan)),
                                                     min_size=4, max_size=4).map(np.array)), max_size=5)


@settings(max_examples=200, deadline=None)
@given(_score_rows, _score_rows)
def test_the_class_distance_matrix_is_the_pairwise_distance(rows_a, rows_b):
    D = class_distance_matrix(rows_a, rows_b)
    assert D.shape == (len(rows_a), len(rows_b))
    for i, a in enumerate(rows_a):
        for j, b in enumerate(rows_b):
            assert D[i, j] == pytest.approx(class_distance(a, b), abs=1e-12)


def test_history_queries_accept_the_airplane_label():
    assert parse_history_parameters("label=airplane") == {"label": "airplane"}
    with pytest.raises(ValueError):
        parse_history_parameters("label=jet")
