import cv2
import numpy as np
import pytest

from common.camera_model import K_from_fov, PinholeCamera
from common.triangulation import closest_points_two_rays, triangulate_rays


def _cams():
    K = K_from_fov(1280, 720, np.radians(60), np.radians(36))
    a = PinholeCamera.from_pose(K, [0, 0, 30], np.radians(35), np.radians(12), 0, (1280, 720))
    b = PinholeCamera.from_pose(K, [200, 0, 25], np.radians(320), np.radians(14), 0, (1280, 720))
    return a, b


def test_two_exact_rays_meet_at_the_point():
    a, b = _cams()
    p = np.array([100.0, 70.0, 60.0])
    rays = [c.pixel_to_ray(c.project([p])[0]) for c in (a, b)]
    t = triangulate_rays([r[0] for r in rays], [r[1][0] for r in rays])
    np.testing.assert_allclose(t.p_enu_m, p, atol=1e-6)
    assert t.gap_m < 1e-6 and t.valid


def test_skew_lines_closest_point_is_the_common_perpendicular_midpoint():
    o1, d1 = np.array([0.0, 0, 0]), np.array([1.0, 0, 0])
    o2, d2 = np.array([0.0, 0, 2]), np.array([0.0, 1, 0])
    p1, p2, t1, t2 = closest_points_two_rays(o1, d1, o2, d2)
    np.testing.assert_allclose(p1, [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p2, [0, 0, 2], atol=1e-12)
    t = triangulate_rays([o1, o2], [d1, d2])
    np.testing.assert_allclose(t.p_enu_m, [0, 0, 1], atol=1e-9)
    assert t.gap_m == pytest.approx(2.0)


def test_matches_cv2_triangulate_points():
    a, b = _cams()
    rng = np.random.default_rng(3)
    P = []
    for c in (a, b):
        R = c.R_enu_from_cam.T
        P.append(c.K @ np.column_stack([R, -R @ c.position_enu_m]))
    for _ in range(20):
        p = np.array([rng.uniform(60, 140), rng.uniform(40, 110), rng.uniform(40, 90)])
        uv = [c.project([p])[0][0] + rng.normal(0, 1.0, 2) for c in (a, b)]
        X = cv2.triangulatePoints(P[0], P[1], uv[0].reshape(2, 1), uv[1].reshape(2, 1))
        X = (X[:3] / X[3]).ravel()
        rays = [c.pixel_to_ray([u]) for c, u in zip((a, b), uv)]
        t = triangulate_rays([r[0] for r in rays], [r[1][0] for r in rays])
        # different criteria (image vs ray distance) agree to a fraction of the error scale
        assert np.linalg.norm(t.p_enu_m - X) < 0.05 * np.linalg.norm(t.p_enu_m - p) + 0.05


def test_covariance_predicts_the_scatter_from_pixel_noise():
    a, b = _cams()
    p = np.array([100.0, 70.0, 60.0])
    rng = np.random.default_rng(4)
    sigma_px = 1.5
    errs, covs = [], []
    for _ in range(400):
        rays = [c.pixel_to_ray(c.project([p])[0] + rng.normal(0, sigma_px, 2)) for c in (a, b)]
        t = triangulate_rays([r[0] for r in rays], [r[1][0] for r in rays],
                             sigma_rad=[sigma_px / c.focal_px for c in (a, b)])
        errs.append(t.p_enu_m - p)
        covs.append(t.cov_enu_m2)
    emp = np.cov(np.array(errs).T)
    pred = np.mean(covs, axis=0)
    # traces agree within 25 %: the covariance is the one pixel noise predicts
    assert np.trace(emp) == pytest.approx(np.trace(pred), rel=0.25)


def test_n_rays_least_squares_and_behind_camera_is_invalid():
    a, b = _cams()
    K = a.K
    c = PinholeCamera.from_pose(K, [100, 170, 35], np.radians(180), np.radians(10), 0, (1280, 720))
    p = np.array([100.0, 70.0, 60.0])
    rays = [cam.pixel_to_ray(cam.project([p])[0]) for cam in (a, b, c)]
    t = triangulate_rays([r[0] for r in rays], [r[1][0] for r in rays])
    np.testing.assert_allclose(t.p_enu_m, p, atol=1e-6)
    # flip one ray: the intersection lies behind its origin
    bad = triangulate_rays([rays[0][0], rays[1][0]], [rays[0][1][0], -rays[1][1][0]])
    assert not bad.valid
    with pytest.raises(ValueError):
        triangulate_rays([rays[0][0]], [rays[0][1][0]])


def test_parallel_rays_are_invalid():
    t = triangulate_rays([[0, 0, 0], [1, 0, 0]], [[0, 1, 0], [0, 1, 0]])
    assert not t.valid
