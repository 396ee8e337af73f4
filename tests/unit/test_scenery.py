"""Ground scenery (opt-in): only below the horizon, textured, deterministic; targets unaffected."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from common.camera_model import K_from_fov, PinholeCamera
from simulators.backgrounds import build_background, pixel_dirs_enu
from simulators.camera_render import render_frame
from simulators.environment import Environment
from simulators.frame_dataset import build_dataset, load_labels
from simulators.targets import TargetState, draw_params

W, H = 640, 360


def _camera(pitch_deg: float, height_m: float = 30.0, yaw_deg: float = 35.0) -> PinholeCamera:
    K = K_from_fov(W, H, np.radians(60.0), 2 * np.arctan(np.tan(np.radians(30.0)) * H / W))
    return PinholeCamera.from_pose(K, [5.0, -3.0, height_m], np.radians(yaw_deg), np.radians(pitch_deg), 0.0,
                                   (W, H))


def _frames(camera, env, seed=3, background=4, states=()):
    a, _ = render_frame(camera, list(states), env, 0.0, np.random.default_rng(seed), background=background)
    b, lb = render_frame(camera, list(states), env, 0.0, np.random.default_rng(seed), background=background,
                         scenery=True)
    return a, b, lb


@pytest.mark.parametrize("pitch_deg,weather", [(2.0, "clear"), (-8.0, "haze"), (6.0, "rain")])
def test_scenery_changes_only_pixels_below_the_horizon(pitch_deg, weather):
    cam = _camera(pitch_deg)
    a, b, _ = _frames(cam, Environment(8000.0, weather))
    below = pixel_dirs_enu(cam)[..., 2] < 0  # rays pointing down from the camera
    changed = np.any(a != b, axis=2)
    assert not np.any(changed & ~below)  # the sky and the skyline above the horizon are untouched
    assert changed[below].mean() > 0.5  # and most of the view below it is now scenery


def test_a_camera_pitched_above_the_horizon_sees_no_scenery():
    cam = _camera(25.0)  # the bottom of a 34 deg tall view is 8 deg above the horizon
    a, b, _ = _frames(cam, Environment.preset("day"))
    assert np.array_equal(a, b)


def test_scenery_shows_vegetation_and_fine_texture():
    cam = _camera(-4.0)
    old = build_background(cam, "clear", 4).radiance  # below the horizon: skyline facades to the bottom
    new = build_background(cam, "clear", 4, scenery=True).radiance
    below = pixel_dirs_enu(cam)[..., 2] < -0.02

    def fine_texture(r):
        g = cv2.cvtColor(np.clip(r, 0, 1).astype(np.float32), cv2.COLOR_BGR2GRAY)
        return np.abs(g - cv2.GaussianBlur(g, (0, 0), 2.0))[below].mean()

    # field rows, crowns, windows, road lines: more fine structure than the window grid (0.014)
    assert fine_texture(new) > 1.3 * fine_texture(old)
    # fields and trees: pixels clearly greener than they are blue or red (BGR); none before
    green = lambda r: np.mean((r[below][:, 1] > 1.3 * r[below][:, 0]) & (r[below][:, 1] > 1.1 * r[below][:, 2]))
    assert green(old) == 0.0 and green(new) > 0.15


def test_scenery_is_deterministic_for_a_seed():
    cam = _camera(0.0)
    env = Environment(3000.0, "clear")
    _, b1, _ = _frames(cam, env, background=7)
    _, b2, _ = _frames(cam, env, background=7)
    _, b3, _ = _frames(cam, env, background=8)
    assert np.array_equal(b1, b2)
    below = pixel_dirs_enu(cam)[..., 2] < 0
    assert np.mean(np.any(b1 != b3, axis=2)[below]) > 0.5  # another variant, another landscape


def test_lit_windows_show_at_night_below_the_horizon():
    cam = _camera(-6.0, height_m=40.0)
    bg = build_background(cam, "clear", 2, scenery=True)
    below = pixel_dirs_enu(cam)[..., 2] < 0
    assert bg.emission_e[..., 0][below].max() > 5.0


@pytest.mark.parametrize("uv,yaw,seed", [((200.3, 300.7), 0.4, 0), ((450.6, 250.2), 2.0, 1)])
def test_target_over_scenery_keeps_its_centroid_on_the_projection(uv, yaw, seed):
    cam = _camera(-3.0)
    assert pixel_dirs_enu(cam)[int(uv[1]), int(uv[0]), 2] < 0  # seen against the ground
    params = draw_params("quadrotor", np.random.default_rng(seed))
    o, d = cam.pixel_to_ray(np.array([uv]))
    st = TargetState(1, params, 0.0, o + d[0] * 12.0, np.zeros(3), yaw)
    env = Environment.preset("dusk")
    with_t, labels = render_frame(cam, [st], env, 0.0, np.random.default_rng(3), background=5, scenery=True)
    without, _ = render_frame(cam, [], env, 0.0, np.random.default_rng(3), background=5, scenery=True)
    diff = np.abs(with_t.astype(float) - without).sum(axis=2)
    ys, xs = np.mgrid[:H, :W]
    c = np.array([(diff * xs).sum(), (diff * ys).sum()]) / diff.sum()
    truth, _ = cam.project(st.p_enu_m[None])
    assert np.linalg.norm(c - truth[0]) < 1.0
    assert labels[0].center_uv_px == pytest.approx(tuple(truth[0]), abs=1e-9)


def test_datasets_take_scenery_as_an_option_recorded_in_meta(tmp_path):
    plain = build_dataset(tmp_path / "plain", 3, 11, frames_per_camera=3, image_size_px=(W, H))
    land = build_dataset(tmp_path / "land", 3, 11, frames_per_camera=3, image_size_px=(W, H), scenery=True)
    mp, rp = load_labels(plain)
    ml, rl = load_labels(land)
    assert "scenery" not in mp and ml["scenery"] is True  # version-1 meta.json as it was without the option
    assert json.loads((plain / "meta.json").read_text()) == {k: v for k, v in ml.items() if k != "scenery"}
    boxes = lambda recs: [[lab["bbox_px"] for lab in r["labels"]] for r in recs]
    assert boxes(rp) == boxes(rl)  # same scenes, same targets
    assert not np.array_equal(np.load(plain / "frames.npy"), np.load(land / "frames.npy"))
