"""The batched conversions of a fusion window (score rows, radar messages) equal the per-item ones."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from common.config import load_site
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from services.fusion.observations import (
    radar_observations,
    radar_observations_many,
    score_rows,
    scores_vector,
)

T0 = 1_700_000_000_000_000_000
MAPS = [
    {"helicopter": 0.2, "quadrotor": 0.7, "bird": 0.1},                     # the v1 classes
    {"helicopter": 0.1, "quadrotor": 0.6, "bird": 0.1, "airplane": 0.2},    # every class
    {"quadrotor": 0.7, "airplane": 0.3},                                    # some
    {"quadrotor": 0.7, "bird": 0.3},                                        # some (v1: absent = 0)
    {},                                                                     # no class
    {"helicopter": 0.34, "quadrotor": 0.33, "bird": 0.33},                  # flat: uninformative
    {"helicopter": 0.25, "quadrotor": 0.25, "bird": 0.25, "airplane": 0.25},
    {"bird": 1.0},                                                          # one class only: no spread
]


@pytest.mark.parametrize("version", [1, 2, 3])
def test_score_rows_equal_scores_vector_for_every_map_shape(version):
    dets = [SimpleNamespace(class_scores=m) for m in MAPS]
    rows = score_rows(dets, [version] * len(dets))
    assert len(rows) == len(MAPS)
    for m, row in zip(MAPS, rows):
        want = scores_vector(m, version)
        if want is None:
            assert row is None, m
        else:
            np.testing.assert_array_equal(row, want)


def test_score_rows_of_nothing_is_empty():
    assert score_rows([], []) == []


def test_radar_observations_many_equal_one_message_at_a_time():
    site = load_site("deploy/sites/demo.toml")
    synth = DetectionSynth(site, np.random.default_rng(3), range_std_m=0.5, angle_std_rad=0.01)
    targets = [SyntheticTarget(i + 1, c, np.array([20.0 * i, 60.0, 50.0]), np.array([3.0, 0.0, 0.0]), T0)
               for i, c in enumerate(("quadrotor", "helicopter", "bird"))]
    msgs = [synth.radar(r, T0 + k * 100_000_000, targets) for k in range(3) for r in synth.suite.radars]
    assert sum(len(m.detections) for m in msgs) > 3
    one = [o for m in msgs for o in radar_observations(m)]
    many = radar_observations_many(msgs)
    assert len(one) == len(many)
    for a, b in zip(one, many):
        assert (a.sensor_id, a.stamp_ns, a.range_m, a.snr_db) == (b.sensor_id, b.stamp_ns, b.range_m, b.snr_db)
        np.testing.assert_array_equal(a.p_enu_m, b.p_enu_m)
        np.testing.assert_array_equal(a.cov_enu_m2, b.cov_enu_m2)
        assert (a.scores is None) == (b.scores is None)
        if a.scores is not None:
            assert all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a.scores, b.scores))


def test_a_windows_rays_equal_each_cameras_own_model_with_lens_distortion_and_resized_images():
    from common.camera_model import resize_uv_px
    from common.config import validate_site
    from services.fusion.observations import SensorSuite, camera_observations_many
    from tests.benchmarks.fusion import ring_site

    cfg = ring_site(6)
    cfg["cameras"][2]["distortion"] = [-0.2, 0.05, 0.001, -0.002]
    site = validate_site(cfg)
    suite = SensorSuite(site)
    synth = DetectionSynth(site, np.random.default_rng(5))
    targets = [SyntheticTarget(i + 1, c, np.array([10.0 * i, -5.0 * i, 50.0]), np.zeros(3), T0)
               for i, c in enumerate(("quadrotor", "bird", "helicopter"))]
    msgs = [synth.camera(c, T0 + k * 100_000_000, targets) for k in range(2) for c in suite.cameras]
    half = msgs[1].model_copy(update={"image_size_px": [640, 360], "detections": [  # a half-size image
        d.model_copy(update={"bbox_px": [x / 2 for x in d.bbox_px]}) for d in msgs[1].detections]})
    msgs[1] = half
    obs = camera_observations_many(msgs, suite)
    assert len(obs) == sum(len(m.detections) for m in msgs) > 10
    assert any(o.sensor_id == "r2-cam" for o in obs)
    i = 0
    for cam_id in dict.fromkeys(m.camera_id for m in msgs if m.detections):
        cam = suite.cameras[cam_id]
        for m in (m for m in msgs if m.camera_id == cam_id):
            s = np.array(m.image_size_px, float) / cam.image_size_px
            uv = resize_uv_px(np.array([d.center_uv_px for d in m.detections], float).reshape(-1, 2), 1.0 / s)
            origin, dirs = cam.pixel_to_ray(uv)
            for d, want in zip(m.detections, dirs):
                o = obs[i]
                i += 1
                assert o.sensor_id == cam_id and o.stamp_ns == m.stamp_ns and o.det_score == d.score
                np.testing.assert_allclose(o.dir_enu, want, rtol=0, atol=1e-12)
                np.testing.assert_array_equal(o.origin_enu_m, origin)
                np.testing.assert_allclose(o.bbox_px, np.array(d.bbox_px) / np.tile(s, 2))
    assert i == len(obs)
