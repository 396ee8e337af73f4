"""Thermal cameras in the simulated deployment and in rendered training sets."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from simulators.frame_dataset import build_dataset, load_labels
from simulators.playback import Player
from simulators.scenario import load_scenario
from tests.unit.test_scenario_playback import _short


def _scenario(tmp_path: Path) -> Path:
    """The playback tests' one-second hover scenario, at night, on the paper site with a thermal camera."""
    p = _short(tmp_path, extra='light = "night"')
    p.write_text(p.read_text().replace("deploy/sites/paper.toml", "deploy/sites/paper-thermal.toml"))
    return p


def test_a_thermal_camera_gets_thermal_frames_and_a_visible_one_visible_frames(tmp_path):
    sc = load_scenario(_scenario(tmp_path))
    assert {c.id: c.modality for c in sc.site.cameras} == {"cam0": "visible", "tcam0": "thermal"}
    player = Player(sc, ["cam0", "tcam0"])
    frames = {}
    for tick in player.ticks[:4]:
        msg, labels = player.produce(tick, 123)
        frames[tick.sensor_id] = (cv2.imdecode(np.frombuffer(msg.jpeg, np.uint8), cv2.IMREAD_COLOR), labels, tick)
    img, labels, tick = frames["tcam0"]
    assert img.shape == (512, 640, 3)
    assert np.abs(img[..., 0].astype(int) - img[..., 2].astype(int)).max() <= 3  # grey (JPEG chroma aside)
    uv, _ = player.cameras["tcam0"].project(sc.states_at(tick.t_s)[0].p_enu_m[None])
    assert np.allclose(labels[0].center_uv_px, uv[0], atol=1e-6)
    assert labels[0].cnr > 10  # at night the heat still shows
    vis_img, vis_labels, _ = frames["cam0"]
    assert vis_img.shape == (1080, 1920, 3) and vis_labels[0].cnr < 1.0  # the visible camera loses it at night
    again, _ = Player(sc, ["tcam0"]).produce(tick, 123)
    assert again.jpeg == player.produce(tick, 123)[0].jpeg  # the same frame in any process


def test_thermal_training_frames_keep_the_label_format(tmp_path):
    d = build_dataset(tmp_path / "t", 6, 4, frames_per_camera=3, image_size_px=(320, 256), modality="thermal")
    meta, recs = load_labels(d)
    frames = np.load(d / "frames.npy")
    assert meta["modality"] == "thermal" and meta["source_size_px"] == [320, 256] and frames.shape == (6, 128, 160, 3)
    assert np.array_equal(frames[..., 0], frames[..., 1])
    labs = [lab for r in recs for lab in r["labels"]]
    assert labs and all({"bbox_px", "center_uv_px", "cnr", "detectable", "cls"} <= set(lab) for lab in labs)
    again = build_dataset(tmp_path / "u", 6, 4, frames_per_camera=3, image_size_px=(320, 256), modality="thermal")
    assert np.array_equal(np.load(again / "frames.npy"), frames)
    assert json.loads((again / "labels.json").read_text()) == recs
    visible_meta, _ = load_labels(build_dataset(tmp_path / "v", 3, 4, frames_per_camera=3, image_size_px=(320, 256)))
    assert "modality" not in visible_meta


def test_an_unknown_modality_is_refused_before_writing(tmp_path):
    with pytest.raises(ValueError, match="modality"):
        build_dataset(tmp_path / "x", 3, 1, modality="uv")
    assert not (tmp_path / "x").exists()
