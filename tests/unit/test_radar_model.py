import numpy as np
import pytest

from common.config import load_site
from common.geodesy import aer2enu, enu2aer, enu2geodetic, geodetic2enu
from common.radar_model import RadarGeometry
from common.sensors import build_radars
from tests.conftest import SITES


def test_geodetic_round_trip_and_enu_convention():
    o = (51.5074, -0.1278, 11.0)
    p = geodetic2enu(51.5084, -0.1268, 41.0, *o)
    assert p[0] > 60 and p[1] > 100 and p[2] == pytest.approx(30.0, abs=0.01)
    np.testing.assert_allclose(enu2geodetic(p, *o), [51.5084, -0.1268, 41.0], atol=1e-9)


def test_azimuth_is_clockwise_from_north():
    aer = enu2aer([[0, 10, 0], [10, 0, 0], [0, 0, 10]])
    np.testing.assert_allclose(aer[0], [0, 0, 10], atol=1e-12)
    np.testing.assert_allclose(aer[1], [np.pi / 2, 0, 10], atol=1e-12)
    assert aer[2, 1] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(aer2enu(np.pi / 2, 0.0, 10.0), [10, 0, 0], atol=1e-9)


def test_rae_round_trip_and_boresight_frame():
    g = RadarGeometry.from_pose([5, 5, 20], np.radians(50), np.radians(20))
    rng = np.random.default_rng(0)
    p = rng.uniform([-100, -100, 0], [200, 200, 120], (100, 3))
    rae = g.enu_to_rae(p)
    np.testing.assert_allclose(g.rae_to_enu(rae[:, 0], rae[:, 1], rae[:, 2]), p, atol=1e-8)
    # a point on the boresight has zero boresight angles
    bore = g.position_enu_m + 50 * g.R_enu_from_bore[:, 1]
    np.testing.assert_allclose(g.enu_to_boresight([bore])[0], [50, 0, 0], atol=1e-9)
    rb = g.enu_to_boresight(p)
    az, el = g.boresight_to_site(rb[:, 1], rb[:, 2])
    np.testing.assert_allclose(np.unwrap(az - rae[:, 1]), 0, atol=1e-9)
    np.testing.assert_allclose(el, rae[:, 2], atol=1e-9)


def test_covariance_matches_monte_carlo():
    g = RadarGeometry.from_pose([0, 0, 0], 0.0, 0.0)
    r, az, el = 100.0, 0.4, 0.3
    s = (0.5, 0.01, 0.015)
    rng = np.random.default_rng(1)
    n = 20000
    pts = g.rae_to_enu(r + rng.normal(0, s[0], n), az + rng.normal(0, s[1], n), el + rng.normal(0, s[2], n))
    emp = np.cov(pts.T)
    pred = g.covariance_enu(r, az, el, *s)
    np.testing.assert_allclose(pred, emp, atol=0.05 * np.abs(pred).max())


def test_radial_velocity_sign():
    g = RadarGeometry.from_pose([0, 0, 0], 0.0, 0.0)
    assert g.radial_velocity_mps([[0, 100, 0]], [[0, 5, 0]])[0] == pytest.approx(5.0)
    assert g.radial_velocity_mps([[0, 100, 0]], [[3, 0, 0]])[0] == pytest.approx(0.0)


def test_site_radars_point_at_the_block():
    radars = build_radars(load_site(SITES / "demo.toml"))
    for g in radars.values():
        rb = g.enu_to_boresight([[100.0, 70.0, 60.0]])[0]
        assert abs(rb[1]) < np.radians(45) and abs(rb[2]) < np.radians(30)
