import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.camera_model import (
    DISTORTION_LENGTHS,
    K_from_fov,
    PinholeCamera,
    bbox_center_uv_px,
    resize_uv_px,
)
from common.config import load_site
from common.sensors import build_cameras
from tests.conftest import SITES


def _cam(yaw=0.3, pitch=0.2, roll=0.05, dist=None):
    K = K_from_fov(1280, 720, np.radians(60), np.radians(36))
    return PinholeCamera.from_pose(K, [10.0, -5.0, 30.0], yaw, pitch, roll, (1280, 720), dist)


def _points_in_front(cam, n, rng):
    uv = np.column_stack([rng.uniform(0, 1280, n), rng.uniform(0, 720, n)])
    o, d = cam.pixel_to_ray(uv)
    r = rng.uniform(5, 800, n)
    return uv, o + d * r[:, None]


def test_paper_eq5_deflection_angles():
    # alpha1 = atan((m1 - l1/2) tan(alpha) / (l1/2)) with alpha the half FOV
    cam = _cam()
    alpha, beta = np.radians(30), np.radians(18)
    m1, n1 = 1000.0, 100.0
    a1 = np.arctan((m1 - 640) * np.tan(alpha) / 640)
    b1 = np.arctan((360 - n1) * np.tan(beta) / 360)
    np.testing.assert_allclose(cam.deflection_angles([[m1, n1]])[0], [a1, b1], rtol=1e-12)


def test_fov_edges_map_to_half_angles():
    cam = PinholeCamera.from_pose(K_from_fov(1280, 720, np.radians(60), np.radians(36)), [0, 0, 0], 0.0, 0.0, 0.0,
                                  (1280, 720))
    _, d = cam.pixel_to_ray([[1280, 360], [640, 0]])
    # yaw 0 looks north: the right image edge is 30 deg east of north, the top edge 18 deg up
    assert np.degrees(np.arctan2(d[0, 0], d[0, 1])) == pytest.approx(30.0)
    assert np.degrees(np.arcsin(d[1, 2])) == pytest.approx(18.0)


def test_optical_axis_follows_yaw_clockwise_from_north_and_pitch():
    cam = _cam(yaw=np.radians(90), pitch=np.radians(10), roll=0.0)
    np.testing.assert_allclose(cam.optical_axis_enu, [np.cos(np.radians(10)), 0, np.sin(np.radians(10))], atol=1e-12)
    uv, front = cam.project([cam.position_enu_m + 100 * cam.optical_axis_enu])
    np.testing.assert_allclose(uv[0], [640, 360], atol=1e-9)
    # a point above the axis appears higher in the image (smaller v)
    uv2, _ = cam.project([cam.position_enu_m + 100 * cam.optical_axis_enu + [0, 0, 5]])
    assert uv2[0, 1] < 360


@pytest.mark.parametrize("dist", [None, [-0.12, 0.03, 0.001, -0.0005, 0.0]])
def test_project_and_pixel_to_ray_are_inverses(dist):
    rng = np.random.default_rng(1)
    cam = _cam(dist=None if dist is None else np.array(dist))
    uv, p = _points_in_front(cam, 200, rng)
    uv2, front = cam.project(p)
    assert front.all()
    np.testing.assert_allclose(uv2, uv, atol=1e-6 if dist is None else 1e-3)


@given(st.floats(-3.1, 3.1), st.floats(-1.4, 1.4), st.floats(-0.5, 0.5))
@settings(max_examples=60, deadline=None)
def test_inverse_property_over_poses(yaw, pitch, roll):
    cam = _cam(yaw, pitch, roll)
    rng = np.random.default_rng(0)
    uv, p = _points_in_front(cam, 20, rng)
    np.testing.assert_allclose(cam.project(p)[0], uv, atol=1e-6)


def test_project_matches_cv2_project_points():
    rng = np.random.default_rng(2)
    dist = np.array([-0.1, 0.02, 0.0005, 0.0002, 0.0])
    for d in (None, dist):
        cam = _cam(dist=d)
        _, p = _points_in_front(cam, 50, rng)
        R_cam_from_enu = cam.R_enu_from_cam.T
        rvec, _ = cv2.Rodrigues(R_cam_from_enu)
        tvec = -R_cam_from_enu @ cam.position_enu_m
        ref, _ = cv2.projectPoints(p.reshape(-1, 1, 3), rvec, tvec, cam.K, d if d is not None else np.zeros(5))
        np.testing.assert_allclose(cam.project(p)[0], ref.reshape(-1, 2), atol=1e-6)


def test_behind_the_camera_is_flagged():
    cam = _cam()
    uv, front = cam.project([cam.position_enu_m - 50 * cam.optical_axis_enu])
    assert not front[0] and np.isnan(uv).all()
    assert not cam.in_view([cam.position_enu_m - 50 * cam.optical_axis_enu])[0]


def test_projection_jacobian_matches_finite_differences():
    cam = _cam()
    p = cam.position_enu_m + 120 * cam.optical_axis_enu + [3.0, -2.0, 4.0]
    J = cam.projection_jacobian(p)
    eps = 1e-4
    num = np.column_stack([(cam.project(p + e)[0][0] - cam.project(p - e)[0][0]) / (2 * eps) for e in np.eye(3) * eps])
    np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-6)


def test_site_cameras_build_from_config():
    cams = build_cameras(load_site(SITES / "demo.toml"))
    centre = np.array([[100.0, 70.0, 60.0]])
    seen = [cid for cid, c in cams.items() if c.in_view(centre)[0]]
    assert len(seen) >= 3, seen  # overlapping coverage over the block's centre


# -- skew with distortion --------------------------------------------------------------
_DIST_14 = np.array([-0.12, 0.03, 0.001, -0.0005, 0.004, 0.002, -0.001, 0.0005, 0.0008, -0.0003, 0.0006, 0.0002,
                     0.004, -0.003])


def _skewed_cam(dist, skew=0.002):
    K = K_from_fov(1280, 720, np.radians(60), np.radians(36))
    K[0, 1] = skew * K[0, 0]  # 0.2 % skew: 2.2 px
    return PinholeCamera.from_pose(K, [10.0, -5.0, 30.0], 0.3, 0.2, 0.05, (1280, 720), dist)


def _cam_points(cam, n, rng):
    xy = np.column_stack([rng.uniform(-0.55, 0.55, n), rng.uniform(-0.32, 0.32, n)])
    p_cam = np.column_stack([xy, np.ones(n)]) * rng.uniform(5, 800, (n, 1))
    return xy, p_cam @ cam.R_enu_from_cam.T + cam.position_enu_m


def test_skew_with_distortion_projects_by_the_brown_conrady_model_then_K():
    # OpenCV's projectPoints drops K[0, 1]; the model must not (it cost 0.7-1.1 px at 0.2 % skew)
    dist = np.array([-0.12, 0.03, 0.001, -0.0005, 0.004])
    cam = _skewed_cam(dist)
    xy, p = _cam_points(cam, 300, np.random.default_rng(3))
    x, y = xy.T
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = cam.K
    ref = np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])
    np.testing.assert_allclose(cam.project(p)[0], ref, atol=1e-8)
    # and the distortion-free path of the same K agrees where the distortion is zero
    plain = _skewed_cam(None)
    np.testing.assert_allclose(_skewed_cam(np.zeros(5)).project(p)[0], plain.project(p)[0], atol=1e-9)


@pytest.mark.parametrize("n_coeffs", DISTORTION_LENGTHS)
def test_skew_with_distortion_round_trips(n_coeffs):
    cam = _skewed_cam(_DIST_14[:n_coeffs])
    _, p = _cam_points(cam, 300, np.random.default_rng(n_coeffs))
    uv, front = cam.project(p)
    assert front.all()
    o, d = cam.pixel_to_ray(uv)
    np.testing.assert_allclose(np.cross(d, p - o), 0.0, atol=1e-6 * 800)  # same ray, < 1 urad
    uv2, _ = cam.project(o + d * np.linalg.norm(p - o, axis=1, keepdims=True))
    np.testing.assert_allclose(uv2, uv, atol=1e-4)


@pytest.mark.parametrize("n_coeffs", [1, 3, 6, 7, 9, 13, 15])
def test_distortion_lengths_opencv_refuses_are_refused_at_construction(n_coeffs):
    with pytest.raises(ValueError, match="distortion"):
        _skewed_cam(np.full(n_coeffs, 0.01))


# -- pixel conventions -------------------------------------------------------------------
def test_box_centre_is_the_centre_pixel_of_the_box():
    # a box around pixel columns 10..20 and rows 4..5 is [10, 4, 21, 6] in edge coordinates;
    # its centre is pixel column 15, and halfway between rows 4 and 5
    np.testing.assert_allclose(bbox_center_uv_px([10, 4, 21, 6]), [15.0, 4.5])
    np.testing.assert_allclose(bbox_center_uv_px([[0, 0, 1280, 720]]), [[639.5, 359.5]])


def test_resize_uv_px_follows_a_resized_image():
    img = np.zeros((720, 1280), np.float32)
    img[301:307, 420:428] = 1.0  # a blob centred on (423.5, 303.5)
    small = cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA)
    for a, scale in ((img, 1.0), (small, 0.5)):
        ys, xs = np.nonzero(a)
        c = np.array([(a[ys, xs] * xs).sum(), (a[ys, xs] * ys).sum()]) / a[ys, xs].sum()
        np.testing.assert_allclose(resize_uv_px([[423.5, 303.5]], scale)[0], c, atol=1e-4)
    np.testing.assert_allclose(resize_uv_px([[-0.5, 719.5]], [0.5, 0.5]), [[-0.5, 359.5]])
