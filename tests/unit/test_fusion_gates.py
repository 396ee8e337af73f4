"""The tracker's camera gate: a camera only gates the tracks that project near its image."""

from __future__ import annotations

import numpy as np
import pytest

from common.config import load_site
from services.fusion.classification import SensorFusion
from services.fusion.observations import CameraObs, SensorSuite
from services.fusion.sensor_bank import SensorBank, near_image
from services.fusion.tracker import Tracker
from tests.conftest import SITES

T0 = 1_700_000_000_000_000_000
T1 = T0 + 100_000_000


@pytest.fixture()
def tracker():
    demo = load_site(SITES / "demo.toml")
    return Tracker(SensorSuite(demo), demo.fusion, SensorFusion("max"))


def _ranged(tracker, p):
    tr = tracker._new_track(T0, np.asarray(p, float), np.eye(3))
    tr.state, tr.ranged = "confirmed", True
    return tr


def _detection(tracker, cam_id, uv) -> CameraObs:
    cam = tracker.suite.cameras[cam_id]
    origin, dirs = cam.pixel_to_ray(np.asarray(uv, float)[None])
    box = np.array([uv[0] - 3, uv[1] - 3, uv[0] + 3, uv[1] + 3])
    return CameraObs(cam_id, tracker.suite.rooftop_of[cam_id], T1, np.asarray(uv, float), 1.0, origin, dirs[0],
                     1e-3, None, 0.9, box)


def _off_axis_point(cam, angle_deg):
    """A point 300 m from the camera, ``angle_deg`` from its optical axis (to its right)."""
    R = cam.R_enu_from_cam  # columns: the camera's x (right), y (down), z (optical axis) in ENU
    a = np.radians(angle_deg)
    return cam.position_enu_m + 300.0 * (np.cos(a) * R[:, 2] + np.sin(a) * R[:, 0])


def test_near_image_is_one_image_size_around_the_centre():
    wh = np.array([1280.0, 720.0])
    uv = np.array([[640.0, 360.0], [-630.0, 0.0], [1930.0, 360.0], [640.0, -370.0], [np.nan, 0.0]])
    assert near_image(uv, wh).tolist() == [True, True, False, False, False]


def test_a_track_nearly_90_degrees_off_a_cameras_axis_takes_none_of_its_detections(tracker):
    cam = tracker.suite.cameras["west-cam1"]
    tr = _ranged(tracker, _off_axis_point(cam, 89.9))
    bank = SensorBank(tracker.suite)
    uvp, front = bank.project([bank.camera_index["west-cam1"]], tr.x[None, None, :3])
    assert front[0, 0] and abs(uvp[0, 0, 0]) > 50 * cam.image_size_px[0]   # in front, far outside the image
    x0 = tr.x.copy()
    tracker.step([_detection(tracker, "west-cam1", (cam.image_size_px[0] - 5.0, 300.0))], [], T1,
                 reporting={"west-cam1"})
    assert tr.last_update_ns == T0 and np.allclose(tr.x[:3], x0[:3] + 0.1 * x0[3:6], atol=1e-6)


def test_a_track_in_view_takes_the_detection_on_it(tracker):
    cam = tracker.suite.cameras["west-cam1"]
    tr = _ranged(tracker, _off_axis_point(cam, 10.0))
    uv, _ = cam.project(tr.x[None, :3])
    tracker.step([_detection(tracker, "west-cam1", uv[0])], [], T1, reporting={"west-cam1"})
    assert tr.last_update_ns == T1
