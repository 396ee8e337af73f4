"""Camera simulator physics: geometry from the shared pinhole model, size ~ 1/range, noise at night."""

from __future__ import annotations

import numpy as np
import pytest

from common.camera_model import K_from_fov, PinholeCamera
from simulators.camera_render import exposure, render_frame
from simulators.environment import Environment
from simulators.targets import TargetState, draw_params

W, H = 1280, 720


@pytest.fixture(scope="module")
def camera() -> PinholeCamera:
    K = K_from_fov(W, H, np.radians(60.0), 2 * np.arctan(np.tan(np.radians(30.0)) * H / W))
    return PinholeCamera.from_pose(K, [0.0, 0.0, 30.0], np.radians(35.0), np.radians(12.0), 0.0, (W, H))


def _target(camera, cls, uv, range_m, seed=0, yaw=0.4, **fixed):
    params = draw_params(cls, np.random.default_rng(seed), **fixed)
    o, d = camera.pixel_to_ray(np.array([uv], float))
    return TargetState(1, params, 0.0, o + d[0] * range_m, np.zeros(3), yaw)


def _pair(camera, states, env, seed=3, t_s=0.0):
    """Frame with the targets and the same frame (same noise) without them."""
    with_t, labels = render_frame(camera, states, env, t_s, np.random.default_rng(seed), background=5)
    without, _ = render_frame(camera, [], env, t_s, np.random.default_rng(seed), background=5)
    return with_t.astype(float), without.astype(float), labels


@pytest.mark.parametrize("uv,yaw,seed", [((400.3, 300.7), 0.4, 0), ((900.6, 450.2), 2.0, 1), ((640.0, 200.5), 4.1, 2)])
def test_rendered_centroid_matches_projection(camera, uv, yaw, seed):
    st = _target(camera, "quadrotor", uv, 25.0, seed=seed, yaw=yaw)
    a, b, labels = _pair(camera, [st], Environment.preset("dusk"))  # long exposure: rotor discs
    diff = np.abs(a - b).sum(axis=2)
    ys, xs = np.mgrid[:H, :W]
    c = np.array([(diff * xs).sum(), (diff * ys).sum()]) / diff.sum()
    truth, _ = camera.project(st.p_enu_m[None])
    assert np.linalg.norm(c - truth[0]) < 1.0
    assert labels[0].center_uv_px == pytest.approx(tuple(truth[0]), abs=1e-9)


@pytest.mark.parametrize("cls", ["quadrotor", "helicopter", "bird"])
def test_pixel_size_halves_when_range_doubles(camera, cls):
    env = Environment.preset("day")
    sizes = []
    for r in (15.0, 30.0):
        st = _target(camera, cls, (640.0, 360.0), r, seed=4)
        _, _, labels = _pair(camera, [st], env)
        x1, y1, x2, y2 = labels[0].bbox_px
        sizes.append(np.hypot(x2 - x1, y2 - y1))
    assert sizes[0] > 40
    assert sizes[0] / sizes[1] == pytest.approx(2.0, rel=0.08)


def _contrast_and_noise(camera, env, seed=0):
    st = _target(camera, "helicopter", (640.0, 360.0), 20.0, seed=seed)
    a, b, labels = _pair(camera, [st], env)
    x1, y1, x2, y2 = (int(v) for v in labels[0].bbox_px)
    core = np.abs(a - b)[y1:y2, x1:x2].sum(axis=2) > 0  # pixels the target changed
    contrast = np.abs(a - b)[y1:y2, x1:x2][core].mean()
    # temporal noise from two background frames with different noise
    b2, _ = render_frame(camera, [], env, 0.0, np.random.default_rng(99), background=5)
    patch = (slice(100, 200), slice(100, 300))
    noise = (b[patch] - b2[patch].astype(float)).std() / np.sqrt(2)
    return contrast, noise, labels[0].cnr


def test_target_contrast_falls_below_noise_at_night(camera):
    c_day, n_day, cnr_day = _contrast_and_noise(camera, Environment.preset("day"))
    c_night, n_night, cnr_night = _contrast_and_noise(camera, Environment.preset("night"))
    assert c_day > 5 * n_day and cnr_day > 5
    assert c_night < n_night and cnr_night < 1.0


def test_haze_lowers_contrast_with_range(camera):
    near = _target(camera, "quadrotor", (640.0, 360.0), 40.0)
    far = _target(camera, "quadrotor", (640.0, 360.0), 1200.0)
    env = Environment(10_000.0, "haze")
    _, _, ln = _pair(camera, [near], env)
    _, _, lf = _pair(camera, [far], env)
    assert lf[0].cnr < 0.2 * ln[0].cnr


def test_exposure_tracks_light():
    sky_day, g_day, t_day = exposure(Environment.preset("day"))
    sky_night, g_night, t_night = exposure(Environment.preset("night"))
    assert sky_day > 1000 * sky_night and t_night > t_day
    assert g_night > g_day


def test_deterministic_for_a_seed(camera):
    states = [_target(camera, c, uv, 30.0, seed=i) for i, (c, uv) in
              enumerate([("quadrotor", (300, 300)), ("helicopter", (700, 400)), ("bird", (1000, 250))])]
    env = Environment(3000.0, "rain")
    a, la = render_frame(camera, states, env, 1.25, np.random.default_rng(11), background=2)
    b, lb = render_frame(camera, states, env, 1.25, np.random.default_rng(11), background=2)
    c, _ = render_frame(camera, states, env, 1.25, np.random.default_rng(12), background=2)
    assert a.shape == (H, W, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and la == lb
    assert not np.array_equal(a, c)


def test_targets_behind_or_outside_are_not_labelled(camera):
    st = _target(camera, "bird", (640.0, 360.0), 30.0)
    behind = TargetState(2, st.params, 0.0, 2 * camera.position_enu_m - st.p_enu_m, np.zeros(3))
    side = TargetState(3, st.params, 0.0, camera.position_enu_m + 30.0 * camera.R_enu_from_cam[:, 0], np.zeros(3))
    _, labels = render_frame(camera, [st, behind, side], Environment.preset("day"), 0.0, np.random.default_rng(0))
    assert [lab.target_id for lab in labels] == [1]


def test_environment_validates():
    with pytest.raises(ValueError):
        Environment(-1.0)
    with pytest.raises(ValueError):
        Environment(10.0, "fog")
    assert Environment.preset("dusk").light_name == "dusk"


def test_an_airplane_at_altitude_is_drawn_at_its_wing_span(camera):
    """A 30 m aircraft 2 km away, 1.2 km up: a few tens of pixels wide, wider than tall."""
    span_m, range_m = 30.0, 2000.0
    st = _target(camera, "airplane", (700.0, 120.0), range_m, seed=5, yaw=1.2, wing_span_m=span_m)
    assert 300.0 <= st.p_enu_m[2] <= 3000.0
    a, b, labels = _pair(camera, [st], Environment.preset("day"))
    (lab,) = labels
    assert lab.cls == "airplane"
    x1, y1, x2, y2 = lab.bbox_px
    f_px = camera.focal_px
    assert 0.4 * f_px * span_m / range_m <= x2 - x1 <= 1.1 * f_px * span_m / range_m
    assert x2 - x1 > y2 - y1  # seen from below and aside: the wings, not the fin, set the width
    assert np.abs(a - b).sum() > 0

