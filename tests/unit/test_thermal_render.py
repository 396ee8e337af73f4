"""Thermal camera simulator physics: shared pinhole geometry, size ~ 1/range, contrast by heat and air."""

from __future__ import annotations

import numpy as np
import pytest

from common.camera_model import K_from_fov, PinholeCamera
from simulators import thermal_targets
from simulators.camera_render import render_frame as render_visible
from simulators.environment import Environment
from simulators.targets import TargetState, draw_params
from simulators.thermal_physics import band_radiance_w_m2sr, thermal_conditions
from simulators.thermal_render import render_frame, render_radiance
from simulators.thermal_scene import build_thermal_background


def _camera(w=640, h=512, hfov_deg=50.0, yaw_deg=35.0, pitch_deg=12.0) -> PinholeCamera:
    K = K_from_fov(w, h, np.radians(hfov_deg), 2 * np.arctan(np.tan(np.radians(hfov_deg / 2)) * h / w))
    return PinholeCamera.from_pose(K, [0.0, 0.0, 30.0], np.radians(yaw_deg), np.radians(pitch_deg), 0.0, (w, h))


@pytest.fixture(scope="module")
def camera() -> PinholeCamera:
    return _camera()


def _target(camera, cls, uv, range_m, seed=0, yaw=0.4, tid=1, **fixed):
    params = draw_params(cls, np.random.default_rng(seed), **fixed)
    o, d = camera.pixel_to_ray(np.array([uv], float))
    return TargetState(tid, params, 0.0, o + d[0] * range_m, np.zeros(3), yaw)


def _pair(camera, states, env, seed=3):
    """Frame with the targets and the same frame (same noise) without them, as floats."""
    a, labels = render_frame(camera, states, env, 0.0, np.random.default_rng(seed), background=5)
    b, _ = render_frame(camera, [], env, 0.0, np.random.default_rng(seed), background=5)
    return a[..., 0].astype(float), b[..., 0].astype(float), labels


@pytest.mark.parametrize("size,uv,yaw,seed", [((640, 512), (200.3, 150.7), 0.4, 0), ((640, 512), (450.6, 300.2), 2.0, 1),
                                               ((320, 256), (160.4, 100.6), 4.1, 2)])
def test_rendered_centroid_matches_projection(size, uv, yaw, seed):
    cam = _camera(*size)
    # 20 m (10 m at 320 px): the hot motors sit in the rotor plane, 3 cm (under a pixel) above the body origin
    st = _target(cam, "quadrotor", uv, 20.0 * size[0] / 640, seed=seed, yaw=yaw)
    a, b, labels = _pair(cam, [st], Environment.preset("night"))
    (lab,) = labels
    x1, y1, x2, y2 = (int(v) for v in lab.bbox_px)
    win = (slice(max(y1 - 4, 0), y2 + 4), slice(max(x1 - 4, 0), x2 + 4))
    diff = np.abs(a - b)[win]  # the AGC shifts far pixels by a level at most: stay near the target
    ys, xs = np.mgrid[win]
    c = np.array([(diff * xs).sum(), (diff * ys).sum()]) / diff.sum()
    truth, _ = cam.project(st.p_enu_m[None])
    assert np.linalg.norm(c - truth[0]) < 1.0
    assert lab.center_uv_px == pytest.approx(tuple(truth[0]), abs=1e-9)
    assert lab.height_px >= 4 and lab.cnr > 10


@pytest.mark.parametrize("cls", ["quadrotor", "helicopter", "bird"])
def test_pixel_size_halves_when_range_doubles(camera, cls):
    sizes = []
    for r in (8.0, 16.0):
        _, labels = render_radiance(camera, [_target(camera, cls, (320.0, 256.0), r, seed=4)], Environment.preset("day"),
                                    0.0, background=5)
        x1, y1, x2, y2 = labels[0].bbox_px
        sizes.append(np.hypot(x2 - x1, y2 - y1))
    assert sizes[0] > 40
    assert sizes[0] / sizes[1] == pytest.approx(2.0, rel=0.08)


@pytest.mark.parametrize("weather", ["clear", "haze", "rain"])
def test_radiance_of_a_body_follows_the_atmosphere(weather):
    """The centre of a bird's body 1 km away: tau (eps L(T) + (1 - eps) L_env) + (1 - tau) L(T_air).

    Seen from below (pitch 60 deg) through a 1 deg lens, so neither wings nor head cover the body's centre."""
    cam = _camera(hfov_deg=1.0, pitch_deg=60.0)
    st = _target(cam, "bird", (320.0, 256.0), 1000.0, seed=1, yaw=0.0, wing_span_m=1.2)
    env = Environment(10_000.0, weather)
    rad, (lab,) = render_radiance(cam, [st], env, 0.0, background=5)
    cond = thermal_conditions(env)
    tau = float(cond.transmission(lab.range_m))
    air_k = float(cond.air_k_at(st.p_enu_m[2]))
    l_air = float(band_radiance_w_m2sr(cond.air_k))
    l_env = 0.5 * (float(cond.sky_radiance_w_m2sr(np.radians(30.0))) + l_air)
    l_body = 0.95 * float(band_radiance_w_m2sr(air_k + thermal_targets.BIRD_BODY_RISE_K)) + 0.05 * l_env
    u, v = (round(x) for x in lab.center_uv_px)
    assert rad[v, u] == pytest.approx(tau * l_body + (1 - tau) * l_air, rel=0.01)
    assert lab.height_px > 8


def test_integrated_contrast_falls_as_range_squared_and_with_haze(camera):
    """Sum of the radiance a quadrotor adds to the frame: its solid angle (1 / R^2) times its
    contrast, which the air takes away with range (clear: little; haze: more)."""
    def signal(r_m, weather):
        env = Environment(10_000.0, weather)
        st = _target(camera, "quadrotor", (320.0, 200.0), r_m, seed=2)
        with_t, (lab,) = render_radiance(camera, [st], env, 0.0, background=5)
        without, _ = render_radiance(camera, [], env, 0.0, background=5)
        return float((with_t - without).sum()) * r_m ** 2, lab

    (s30, l30), (s100, _), (s300, l300) = (signal(r, "clear") for r in (30.0, 100.0, 300.0))
    # within 20 %: parts overlapping inside one pixel composite as if uncorrelated (measured: +9 % at 100 m, +14 % at 300 m)
    assert s100 == pytest.approx(s30, rel=0.2) and s300 == pytest.approx(s30, rel=0.2)
    assert l300.cnr < 0.7 * l30.cnr  # a pixel or two, blurred by the optics: less contrast per pixel
    haze, clear = signal(1500.0, "haze")[0], signal(1500.0, "clear")[0]
    assert haze < 0.8 * clear


def test_hotter_motors_give_more_contrast(camera, monkeypatch):
    st = _target(camera, "quadrotor", (320.0, 256.0), 6.0, seed=3)  # motors 4 px wide
    env = Environment.preset("day")
    without, _ = render_radiance(camera, [], env, 0.0, background=5)

    def measure():
        a, b, (lab,) = _pair(camera, [st], env)
        with_t, _ = render_radiance(camera, [st], env, 0.0, background=5)
        return with_t - without, lab.cnr, float(np.abs(a - b).sum())

    delta0, cnr0, dn0 = measure()
    hot = np.unravel_index(np.argmax(delta0), delta0.shape)  # a motor's pixel
    monkeypatch.setattr(thermal_targets, "MOTOR_RISE_K", thermal_targets.SHELL_RISE_K)  # motors as warm as the shell
    delta1, cnr1, dn1 = measure()
    assert delta1[hot] < 0.7 * delta0[hot] and cnr1 < cnr0 and dn1 < dn0


@pytest.mark.parametrize("range_m", [15.0, 30.0])
def test_a_quadrotor_is_about_as_tall_as_in_real_thermal_video(camera, range_m):
    """The hot blob of a real quadrotor (the ir split's training videos, blobs 7-24 px tall) is
    1.5-1.7x wider than tall; landing legs, gimbal and a warm shell give ours that shape (a flat
    airframe alone: 2.4-2.9x)."""
    env = Environment.preset("night")
    without, _ = render_radiance(camera, [], env, 0.0, background=5)
    aspects = []
    for seed in range(6):
        st = _target(camera, "quadrotor", (320.0, 200.0), range_m, seed=seed, yaw=0.3 * seed)
        with_t, _ = render_radiance(camera, [st], env, 0.0, background=5)
        d = with_t - without
        ys, xs = np.nonzero(d > 0.35 * d.max())
        aspects.append((xs.max() - xs.min() + 1) / (ys.max() - ys.min() + 1))
    assert 1.2 <= float(np.median(aspects)) <= 2.1


def test_day_and_night_keep_the_target_and_change_the_ground():
    cam = _camera(pitch_deg=-2.0)  # half sky, half ground
    st = _target(cam, "quadrotor", (320.0, 120.0), 40.0, seed=5)
    rad_day, (l_day,) = render_radiance(cam, [st], Environment.preset("day"), 0.0, background=5)
    rad_night, (l_night,) = render_radiance(cam, [st], Environment.preset("night"), 0.0, background=5)
    assert l_day.cnr > 20 and l_night.cnr > 20 and l_night.cnr == pytest.approx(l_day.cnr, rel=0.5)
    sky_day, ground_day = np.median(rad_day[:60]), np.median(rad_day[-60:])
    sky_night, ground_night = np.median(rad_night[:60]), np.median(rad_night[-60:])
    assert ground_day > sky_day and ground_night > sky_night  # the sky is cold
    assert (ground_day - sky_day) > 1.2 * (ground_night - sky_night)  # the sun heats the ground by day


def test_clouds_are_warmer_than_clear_sky():
    cam = _camera(pitch_deg=40.0)
    clear = build_thermal_background(cam, thermal_conditions(Environment(10_000.0, "clear")), 7)
    overcast = build_thermal_background(cam, thermal_conditions(Environment(10_000.0, "rain")), 7)
    assert np.median(overcast[:100]) > np.median(clear[:100])
    assert clear[:100].max() > np.percentile(clear[:100], 5) * 1.05 or clear[:100].std() > 0  # some clouds in a clear sky


def test_deterministic_for_a_seed_and_fixed_pattern_per_camera():
    cam, other = _camera(320, 256), _camera(320, 256, yaw_deg=80.0)
    st = [_target(cam, c, uv, 20.0, seed=i, tid=i) for i, (c, uv) in enumerate([("quadrotor", (80, 60)),
                                                                                ("helicopter", (200, 90)),
                                                                                ("bird", (250, 150))])]
    env = Environment(3000.0, "haze")
    a, la = render_frame(cam, st, env, 1.25, np.random.default_rng(11), background=2)
    b, lb = render_frame(cam, st, env, 1.25, np.random.default_rng(11), background=2)
    c, _ = render_frame(cam, st, env, 1.25, np.random.default_rng(12), background=2)
    assert a.shape == (256, 320, 3) and a.dtype == np.uint8 and np.array_equal(a[..., 0], a[..., 2])
    assert np.array_equal(a, b) and la == lb and not np.array_equal(a, c)

    def stripes(camera, seeds):
        mean = np.mean([render_frame(camera, [], env, 0.0, np.random.default_rng(s))[0][:80, :, 0] for s in seeds], 0)
        col = mean.mean(axis=0)
        return col - np.convolve(col, np.ones(9) / 9, mode="same")

    s1, s2, s_other = stripes(cam, range(4)), stripes(cam, range(10, 14)), stripes(other, range(4))
    inner = slice(8, -8)
    assert np.corrcoef(s1[inner], s2[inner])[0, 1] > 0.7  # column pattern fixed for the camera
    assert abs(np.corrcoef(s1[inner], s_other[inner])[0, 1]) < 0.3  # another camera has its own


def test_labels_share_the_visible_format_and_geometry(camera):
    st = _target(camera, "helicopter", (300.0, 200.0), 15.0, seed=6)
    _, (lt,) = render_radiance(camera, [st], Environment.preset("day"), 0.0)
    _, (lv,) = render_visible(camera, [st], Environment.preset("day"), 0.0, np.random.default_rng(0))
    assert set(lt.as_dict()) == set(lv.as_dict()) and lt.center_uv_px == lv.center_uv_px
    assert np.allclose(lt.bbox_px, lv.bbox_px, atol=2.0)  # one airframe; the exhaust is not in the box


def test_only_targets_mostly_in_front_and_inside_are_labelled(camera):
    params = draw_params("bird", np.random.default_rng(0))
    ahead = camera.position_enu_m + 30.0 * camera.optical_axis_enu

    def at(tid, p_enu_m):
        return TargetState(tid, params, 0.0, np.asarray(p_enu_m, float), np.zeros(3))

    w, _ = camera.image_size_px
    o, d = camera.pixel_to_ray(np.array([[w - 0.5, 256.0]]))  # centred on the right edge: half inside
    edge = o + d[0] * 30.0
    states = [at(1, ahead), at(2, 2 * camera.position_enu_m - ahead), at(3, camera.position_enu_m + [0, 0, 30.0]),
              at(4, edge)]
    _, labels = render_radiance(camera, states, Environment.preset("night"), 0.0)
    assert [lab.target_id for lab in labels] == [1, 4]
    assert labels[1].bbox_px[2] == w and labels[1].bbox_px[0] < w - 2
