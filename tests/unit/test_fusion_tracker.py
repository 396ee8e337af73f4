"""Tracker lifecycle on detections made from synthetic truth: what gets confirmed (and alerts)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common.config import load_site
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget, run_synthetic
from services.fusion.classification import ClassBelief, SensorFusion
from services.fusion.duplicates import camera_orphans, stale_beside_fresh
from services.fusion.engine import build_engine
from services.fusion.observations import CameraObs, RadarObs, SensorSuite
from services.fusion.track import Track
from services.fusion.tracker import Tracker, TrackerParams
from tests.conftest import SITES

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def demo():
    return load_site(SITES / "demo.toml")


def run_with_radar_outliers(site, params: TrackerParams) -> tuple[dict, SyntheticTarget, SyntheticTarget]:
    """One quadrotor seen by every sensor; west-radar also reports it 10 m off, every dwell,
    with its usual (small) covariance -- a direction-finding outlier that persists while
    the geometry does, as recorded in the city-demo run. The other sensors see nothing there."""
    real = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([2.0, 0.5, 0.0]), T0)
    phantom = SyntheticTarget(2, "quadrotor", real.p0_enu_m + np.array([0.0, 10.0, 0.0]), real.v_enu_mps, T0)
    out = run_synthetic(build_engine(site, params=params), DetectionSynth(site, np.random.default_rng(11)),
                        [real], T0, 3.0, camera_fps=5.0, radar_hz=4.0, tail_s=3.0,
                        visible=lambda s, _t: [real, phantom] if s == "west-radar" else [real])
    return out, real, phantom


def near(p, target, t_ns, tol_m=3.0) -> bool:
    return p is not None and float(np.linalg.norm(np.asarray(p) - target.p_at(t_ns))) < tol_m


def test_with_the_support_rule_a_track_fed_by_one_radars_outliers_is_not_confirmed(demo):
    out, real, phantom = run_with_radar_outliers(demo, replace(TrackerParams(), confirm_min_support=0.5))
    # the outliers do start a track (tentative), but it never confirms, so it never alerts
    at_phantom = [tr for tl in out["tracks"] for tr in tl.tracks if near(tr.p_enu_m, phantom, tr.stamp_ns)]
    assert at_phantom and all(tr.state == "tentative" for tr in at_phantom)
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) == 1 and near(new[0].p_enu_m, real, new[0].stamp_ns) and new[0].label == "quadrotor"
    assert {a.track_id for a in out["alerts"]} == {new[0].track_id}


def test_without_the_support_rule_the_outliers_raise_a_second_alert(demo):
    """The same run with the support requirement off (the default): what the rule stops."""
    out, _, phantom = run_with_radar_outliers(demo, TrackerParams())
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) >= 2  # the ghost confirms, is dropped by its quality, restarts and confirms again
    assert sum(near(a.p_enu_m, phantom, a.stamp_ns) for a in new) == len(new) - 1


# -- bearing-only tracks superseded by a ranged track ----------------------------------------------
QUAD, BIRD = np.array([0.1, 0.8, 0.1, np.nan]), np.array([0.05, 0.05, 0.9, np.nan])  # 3-class sensors: airplane not scored
T1 = T0 + 200_000_000


def bearing_and_ranged(demo, perpendicular_offset_m: float):
    """A confirmed bearing-only track from west-cam1 (its range prior 60 m too far, the
    camera's quadrotor), and a confirmed ranged track (the radar's bird) ``offset`` metres
    off that ray at the true range."""
    suite = SensorSuite(demo)
    tracker = Tracker(suite, demo.fusion, SensorFusion("max"))
    cam = suite.cameras["west-cam1"]
    p_true = np.array([100.0, 70.0, 55.0])
    o = cam.position_enu_m
    u = (p_true - o) / np.linalg.norm(p_true - o)
    ray = tracker._new_track(T0, p_true + 60.0 * u, np.eye(3))
    ray.state, ray.last_ray, ray.last_ray_sigma_rad = "confirmed", (o, u), 1e-3
    ray.sensors_seen_ns = {"west-cam1": T0}
    ray.belief.update(QUAD, T0)
    side = np.cross(u, [0.0, 0.0, 1.0])
    p_ranged = p_true + perpendicular_offset_m * side / np.linalg.norm(side)
    ranged = tracker._new_track(T0, p_ranged, 0.25 * np.eye(3))
    ranged.state, ranged.ranged, ranged.range_ns = "confirmed", True, T0  # a radar point at T0
    ranged.belief.update(BIRD, T0)
    return tracker, ray, ranged


def west_cam1_detection(tracker, p_enu_m, scores) -> CameraObs:
    cam = tracker.suite.cameras["west-cam1"]
    uv, front = cam.project(np.asarray(p_enu_m, float)[None])
    assert front[0]
    origin, dirs = cam.pixel_to_ray(uv)
    box = np.array([uv[0, 0] - 3, uv[0, 1] - 3, uv[0, 0] + 3, uv[0, 1] + 3])
    return CameraObs("west-cam1", "west", T1, uv[0], 1.0, origin, dirs[0], 1e-3, scores, 0.9, box)


def west_radar_detection(tracker, p_enu_m, scores) -> RadarObs:
    geo = tracker.suite.radars["west-radar"]
    r, az, el = geo.enu_to_rae(np.asarray(p_enu_m, float)[None])[0]
    return RadarObs("west-radar", "west", T1, np.asarray(p_enu_m, float), 0.25 * np.eye(3), float(r), float(az),
                    float(el), 0.0, scores, 30.0)


def test_bearing_only_track_replaced_by_the_ranged_track_its_camera_now_feeds(demo):
    tracker, ray, ranged = bearing_and_ranged(demo, 0.5)
    res = tracker.step([west_cam1_detection(tracker, ranged.x[:3], BIRD)], [], T1, reporting={"west-cam1"})
    assert res.merged_track_ids == [ray.track_id]
    assert [t.track_id for t in tracker.tracks] == [ranged.track_id] and ray.state == "lost"
    assert ranged.last_update_ns == T1  # the ranged track took the detection
    _, removed = tracker.maintain(T1)
    assert [t.track_id for t in removed] == [ray.track_id]


def test_bearing_only_track_its_camera_still_feeds_is_dropped_for_an_observed_ranged_track_on_its_ray(demo):
    """The camera calls the bird a quadrotor (its detection goes to the ray track of that
    class) while the radar feeds the ranged bird track on the same ray: one object."""
    tracker, ray, ranged = bearing_and_ranged(demo, 0.5)
    cams = [west_cam1_detection(tracker, ray.last_ray[0] + 80.0 * ray.last_ray[1], QUAD)]
    res = tracker.step(cams, [west_radar_detection(tracker, ranged.x[:3], BIRD)], T1, reporting={"west-cam1"})
    assert ray.last_update_ns == T1 and ranged.last_update_ns == T1  # both were fed
    assert res.merged_track_ids == [ray.track_id]
    assert [t.track_id for t in tracker.tracks] == [ranged.track_id]


def test_a_ranged_track_fed_by_rays_alone_for_range_lost_s_is_bearing_only_and_superseded(demo):
    """A ranged track whose range nothing has measured for ``range_lost_s`` (one camera feeds it) drifts
    along that camera's ray; it is bearing-only again, held at its range, and the observed ranged track on
    the ray replaces it."""
    tracker, ghost, ranged = bearing_and_ranged(demo, 0.5)
    ghost.ranged, ghost.range_ns, ghost.x[3:] = True, T0, np.array([3.0, 4.0, 5.0])
    ghost.last_update_ns = T0 + 1
    lost_s = tracker.params.range_lost_s
    assert not ghost.lose_range(T0 + int(0.9 * lost_s * 1e9), lost_s)  # not yet
    o, u = ghost.last_ray
    along = float(ghost.x[3:] @ u)
    assert abs(along) > 1.0
    assert ghost.lose_range(T0 + int(1.01 * lost_s * 1e9), lost_s)
    assert not ghost.ranged and abs(float(ghost.x[3:] @ u)) < 1e-9  # no line-of-sight velocity left
    assert ghost.range_prior_m == pytest.approx(float(np.linalg.norm(ghost.x[:3] - o)))
    ranged.range_ns = T1
    res = tracker.step([], [west_radar_detection(tracker, ranged.x[:3], BIRD)], T1, reporting={"west-cam1"})
    assert res.merged_track_ids == [ghost.track_id]
    fresh = bearing_and_ranged(demo, 0.5)[2]  # measured in 3D since its last ray: stays ranged
    fresh.last_ray, fresh.last_update_ns, fresh.range_ns = (o, u), T0, T0
    assert not fresh.lose_range(T0 + 10**10, lost_s) and fresh.ranged


@pytest.mark.parametrize("case", ["off the ray", "ranged track only coasting", "nothing reported"])
def test_bearing_only_track_is_kept_otherwise(demo, case):
    tracker, ray, ranged = bearing_and_ranged(demo, 25.0 if case == "off the ray" else 0.5)
    reporting = {"west-cam1"}
    if case == "off the ray":  # observed, but not on the ray
        cams = [west_cam1_detection(tracker, ranged.x[:3], BIRD)]
    elif case == "ranged track only coasting":  # the camera feeds the ray; nothing observes the ranged track
        cams = [west_cam1_detection(tracker, ray.last_ray[0] + 80.0 * ray.last_ray[1], QUAD)]
    else:
        cams, reporting = [], set()
    res = tracker.step(cams, [], T1, reporting=reporting)
    assert ray.track_id not in res.merged_track_ids
    assert {t.track_id for t in tracker.tracks} >= {ray.track_id, ranged.track_id}


# -- a stale track kept alive beside the one its camera sees --------------------------------------
def _track(track_id, p_enu_m, seen_ns, ranged=True, state="confirmed"):
    t = Track(track_id, np.r_[p_enu_m, 0.0, 0.0, 0.0], np.eye(6), T0 + 2_000_000_000, T0, ClassBelief())
    t.ranged, t.state, t.sensors_seen_ns = ranged, state, dict(seen_ns)
    return t


def test_camera_orphans_drops_the_ranged_track_a_seeing_camera_stopped_feeding():
    # the paper scenarios' swap: the helicopter's track (1) lingers on the drone's radar detections
    # while cam0, which sees that spot, feeds only the drone's track (2)
    now = T0 + 2_000_000_000
    stale, fresh = {"cam0": T0, "rad0": now}, {"cam0": now, "rad0": now}
    tracks = [_track(1, [0.0, 7.0, 4.0], stale), _track(2, [0.3, 7.0, 4.0], fresh)]
    def sees(cams, p_enu_m):  # cam0 sees everything
        return np.ones((len(cams), len(p_enu_m)), bool)

    def blind_at_x0(cams, p_enu_m):  # cam0 cannot see the stale track's spot (x = 0)
        return np.repeat((np.asarray(p_enu_m)[:, 0] > 0.1)[None], len(cams), 0)

    args = (now, 4.0, 16.3)
    assert camera_orphans(tracks, {1: {"rad0"}, 2: {"cam0", "rad0"}}, ["cam0"], sees, *args) == {0}
    # not when the camera fed it within stale_s (one missed frame), nor when it feeds both
    # (two objects it resolves), nor when it cannot see the spot, nor for far-apart tracks
    recent = [_track(1, [0.0, 7.0, 4.0], {"cam0": now - 200_000_000}), tracks[1]]
    assert camera_orphans(recent, {1: {"rad0"}, 2: {"cam0"}}, ["cam0"], sees, *args) == set()
    assert camera_orphans(tracks, {1: {"cam0"}, 2: {"cam0"}}, ["cam0"], sees, *args) == set()
    assert camera_orphans(tracks, {1: {"rad0"}, 2: {"cam0"}}, ["cam0"], blind_at_x0, *args) == set()
    apart = [_track(1, [0.0, 30.0, 4.0], stale), tracks[1]]
    assert camera_orphans(apart, {1: {"rad0"}, 2: {"cam0"}}, ["cam0"], sees, *args) == set()
    # a tentative or bearing-only neighbour is not judged here (other rules cover them)
    assert camera_orphans([_track(1, [0.0, 7.0, 4.0], stale, state="tentative"), tracks[1]],
                          {1: {"rad0"}, 2: {"cam0"}}, ["cam0"], sees, *args) == set()


# -- a track that lost its object in a sharp turn, beside the one that took it up -------------------
def _moving(track_id, p_enu_m, v_enu_mps, stamp_ns, first_ns, seen):
    t = Track(track_id, np.r_[p_enu_m, v_enu_mps], np.eye(6), stamp_ns, first_ns, ClassBelief(),
              last_update_ns=stamp_ns)
    t.ranged, t.state, t.sensors_seen_ns = True, "confirmed", {s: stamp_ns for s in seen}
    return t


def test_a_stale_track_goes_when_a_younger_one_fed_by_its_sensor_took_up_its_object():
    # the object flew north at 18 m/s, turned east at t = 1 s; its track (1) took nothing since,
    # a new track (2) started at 1.1 s from the same radar and is now (1.8 s) 13 m east of the turn
    t1, now = T0 + 1_000_000_000, T0 + 1_800_000_000
    old = _moving(1, [0.0, 18.0, 60.0], [0.0, 18.0, 0.0], t1, T0, ["rad0", "cam0"])
    new = _moving(2, [13.0, 18.0, 60.0], [18.0, 0.0, 0.0], now, T0 + 1_100_000_000, ["rad0"])
    fed = {2: {"rad0"}}
    assert stale_beside_fresh([old, new], fed, now, 0.5, 0.8) == {0}
    # not while the old one is quiet for less than stale_s, nor if no sensor of the old one feeds the new,
    # nor when the new one is out of reach, older than the old one, or of another class
    assert stale_beside_fresh([old, new], fed, t1 + 300_000_000, 0.5, 0.8) == set()
    assert stale_beside_fresh([old, new], {2: {"rad9"}}, now, 0.5, 0.8) == set()
    far = _moving(2, [60.0, 18.0, 60.0], [18.0, 0.0, 0.0], now, T0 + 1_100_000_000, ["rad0"])
    assert stale_beside_fresh([old, far], fed, now, 0.5, 0.8) == set()
    elder = _moving(2, [13.0, 18.0, 60.0], [18.0, 0.0, 0.0], now, T0 - 1, ["rad0"])
    assert stale_beside_fresh([old, elder], fed, now, 0.5, 0.8) == set()
    bird = _moving(2, [13.0, 18.0, 60.0], [18.0, 0.0, 0.0], now, T0 + 1_100_000_000, ["rad0"])
    bird.belief.update(np.array([0.0, 0.0, 1.0, 0.0]), now)
    old.belief.update(np.array([0.0, 1.0, 0.0, 0.0]), t1)
    assert stale_beside_fresh([old, bird], fed, now, 0.5, 0.8) == set()


def test_a_track_started_from_a_3d_point_is_ranged_from_that_point_on(demo):
    """A seed (triangulated or radar point) counts as a 3D update: a ray that follows within
    ``range_lost_s`` leaves the track ranged."""
    tracker = Tracker(SensorSuite(demo), demo.fusion, SensorFusion("max"))
    tracker.step([], [west_radar_detection(tracker, np.array([100.0, 70.0, 55.0]), BIRD)], T1)
    (tr,) = tracker.tracks
    assert tr.ranged and tr.range_ns == T1
    cam = tracker.suite.cameras["west-cam1"].position_enu_m
    tr.last_ray, tr.last_update_ns = (cam, (tr.x[:3] - cam) / np.linalg.norm(tr.x[:3] - cam)), T1 + 1
    assert not tr.lose_range(T1 + 10**9, tracker.params.range_lost_s) and tr.ranged
