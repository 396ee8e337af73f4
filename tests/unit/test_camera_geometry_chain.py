"""Pixel conventions end to end: render -> box -> camera agent -> fusion ray -> triangulation.

The renderer draws with the camera model (pixel centres at integers) and labels boxes
edge-style, as detectors and labelled datasets do; the camera agent turns a box into
``center_uv_px`` with :func:`common.camera_model.bbox_center_uv_px` and fusion turns that into
a ray. A half-pixel slip anywhere on the way (the old agent took the box midpoint as the
pixel: +0.5 px right and down, 0.45 mrad) biases every triangulated point; these bounds
fail with it: here it gives a mean offset of (0.45, 0.59) px and a mean 3D error of 0.14 m
(median 0.16 m), against (-0.06, 0.09) px and 0.02 m (median 0.06 m) now.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from common.config import load_site
from common.triangulation import triangulate_rays
from services.camera.agent import CameraAgent
from services.camera.frame_source import Frame
from services.fusion.observations import SensorSuite, camera_observations_many
from simulators.camera_render import render_frame
from simulators.environment import Environment
from simulators.targets import TargetState, draw_params
from tests.conftest import SITES

CAMERAS = ("west-cam1", "east-cam1")  # two rooftops 200 m apart, both looking over the block
N_TARGETS = 16


@dataclass
class _Out:
    boxes_px: np.ndarray
    scores: np.ndarray
    class_probs: np.ndarray


class LabelDetector:
    """A perfect detector: returns the rendered frame's label boxes (edge-style, as trained)."""

    def __init__(self):
        self.boxes_px = np.zeros((0, 4))

    def detect(self, bgr):
        k = len(self.boxes_px)
        return _Out(self.boxes_px, np.full(k, 0.9), np.tile([0.1, 0.8, 0.1], (k, 1)))


@pytest.fixture(scope="module")
def chain():
    """Per target: truth, the published centres and rays' triangulation, the true projections."""
    site = load_site(SITES / "demo.toml")
    suite = SensorSuite(site)
    detector = LabelDetector()
    agents = {c: CameraAgent(site, c, detector, publish_appearance=False) for c in CAMERAS}
    rng = np.random.default_rng(7)
    env = Environment.preset("day")
    out = []
    for k in range(N_TARGETS):
        p_enu_m = np.array([rng.uniform(60, 140), rng.uniform(120, 220), rng.uniform(45, 90)])
        # a quadrotor body without arms or rotors: an ellipsoid centred on p_enu_m (2 m x 0.6 m),
        # so the box's centre is the target's projection up to rasterisation
        params = replace(draw_params("quadrotor", np.random.default_rng(k), blade_length_m=1.5), rotors=())
        state = TargetState(1, params, 0.0, p_enu_m, np.zeros(3), float(rng.uniform(0, 2 * np.pi)))
        msgs, offsets_px = [], []
        for c in CAMERAS:
            cam = suite.cameras[c]
            bgr, labels = render_frame(cam, [state], env, 0.0, np.random.default_rng(k), background=1)
            assert len(labels) == 1
            detector.boxes_px = np.array([labels[0].bbox_px])
            msg = agents[c].process(Frame(bgr, 1_700_000_000_000_000_000 + k * 10**8, k))
            assert len(msg.detections) == 1
            msgs.append(msg)
            truth_uv_px, _ = cam.project(p_enu_m[None])
            offsets_px.append(np.asarray(msg.detections[0].center_uv_px) - truth_uv_px[0])
        obs = camera_observations_many(msgs, suite)
        tri = triangulate_rays([o.origin_enu_m for o in obs], [o.dir_enu for o in obs])
        assert tri.valid
        out.append((p_enu_m, tri.p_enu_m, np.array(offsets_px)))
    return out


def test_published_centre_is_the_projection_of_the_target(chain):
    offsets_px = np.concatenate([o for _, _, o in chain])  # (2 N, 2)
    bias_px = offsets_px.mean(axis=0)
    assert np.linalg.norm(bias_px) < 0.2, bias_px  # the old half-pixel slip gave (0.45, 0.59)
    assert np.abs(offsets_px).max() < 1.2  # old: 1.48


def test_triangulated_point_has_no_half_pixel_bias(chain):
    err_enu_m = np.array([est - truth for truth, est, _ in chain])
    # 0.5 px at ~170 m range is ~8 cm per ray; the old convention put the mean error at 0.14 m
    assert np.linalg.norm(err_enu_m.mean(axis=0)) < 0.05, err_enu_m.mean(axis=0)
    assert np.median(np.linalg.norm(err_enu_m, axis=1)) < 0.1
