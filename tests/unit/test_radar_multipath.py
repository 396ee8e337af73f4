"""Rooftop multipath in the radar simulator: image geometry, path lengths, and the direct echo kept."""

import numpy as np

from common.config import load_site
from common.sensors import build_radar_geometry
from services.radar.detection import integrate
from services.radar.range_profile import range_fft
from simulators.radar_echo import synthesize_dwell
from simulators.radar_multipath import Multipath, _path_echo, bounce_paths, mirror_scatterers
from simulators.radar_scatterers import line_echo, target_scatterers
from simulators.targets import TargetParams, TargetState, draw_params
from tests.conftest import SITES


def _radar():
    site = load_site(SITES / "demo.toml")
    r = site.radar("west-radar")
    return r, build_radar_geometry(site, r)


def test_image_is_the_mirror_below_the_surface_and_mirroring_twice_is_identity():
    rng = np.random.default_rng(0)
    st = TargetState(1, draw_params("quadrotor", rng), 0.0, np.array([10.0, 80.0, 30.0]), np.array([1.0, 0, 0.2]))
    sc = target_scatterers(st, np.linspace(0, 0.04, 16))
    img = mirror_scatterers(sc, 12.0)
    assert np.allclose(img.body_enu_m[:, 2], 24.0 - sc.body_enu_m[:, 2])
    assert np.allclose(img.body_enu_m[:, :2], sc.body_enu_m[:, :2])
    back = mirror_scatterers(img, 12.0)
    assert np.allclose(back.line_end_enu_m, sc.line_end_enu_m) and np.allclose(back.point_enu_m, sc.point_enu_m)


def test_path_echo_of_a_scatterer_with_itself_is_the_monostatic_echo():
    rng = np.random.default_rng(1)
    st = TargetState(1, draw_params("helicopter", rng), 0.0, np.array([5.0, 60.0, 20.0]), np.zeros(3))
    sc = target_scatterers(st, np.linspace(0, 0.02, 64))
    radar_enu = np.array([0.0, 0.0, 15.0])
    lam = 0.03
    mono = (np.sqrt(sc.point_rcs_m2)[:, None] * np.exp(-4j * np.pi * np.linalg.norm(sc.point_enu_m - radar_enu,
                                                                                      axis=-1) / lam)).sum(0)
    mono = mono + (np.sqrt(sc.line_rcs_m2)[:, None] * line_echo(sc.line_start_enu_m, sc.line_end_enu_m,
                                                                radar_enu, lam)).sum(0)
    assert np.allclose(_path_echo(sc, sc, radar_enu, lam), mono, rtol=1e-6, atol=1e-9)


def test_no_reflection_leaves_the_direct_echo_and_a_high_radar_sees_the_bounce_further_out():
    r, g = _radar()
    body = TargetParams("bird", 0.3, 0.1, 0.05, (), body_rcs_m2=0.05)
    p = g.rae_to_enu(120.0, r.yaw_rad, r.pitch_rad)
    st = TargetState(1, body, 0.0, p, np.zeros(3))
    direct = synthesize_dwell(r, g, [st], 0.0, np.random.default_rng(2), clutter=False, noise=False)
    rho0 = synthesize_dwell(r, g, [st], 0.0, np.random.default_rng(2), clutter=False, noise=False,
                            multipath=Multipath(float(g.position_enu_m[2] - 2.0), rho=0.0))
    assert np.allclose(direct, rho0, atol=1e-12)
    # a roof 2 m under the radar: the bounce paths fall in the target's own bin and interfere
    # with it (never more than the coherent bound (1 + rho)^2 in amplitude)
    z_s = float(g.position_enu_m[2] - 2.0)
    x = synthesize_dwell(r, g, [st], 0.0, np.random.default_rng(2), clutter=False, noise=False,
                         multipath=Multipath(z_s, rho=0.5))
    pd, pm = integrate(range_fft(direct)), integrate(range_fft(x))
    k = int(np.argmax(pd))
    assert int(np.argmax(pm)) == k
    assert abs(pm[k] / pd[k] - 1.0) > 0.01 and pm[k] / pd[k] <= 1.5 ** 4


def test_bounce_paths_have_the_image_path_lengths():
    rng = np.random.default_rng(3)
    st = TargetState(1, draw_params("bird", rng), 0.0, np.array([0.0, 90.0, 40.0]), np.array([0.0, 2.0, 0.0]))
    sc = target_scatterers(st, np.linspace(0, 0.04, 8))
    radar_enu = np.array([0.0, 0.0, 12.0])
    img_body, paths = bounce_paths(sc, Multipath(10.0, 0.3), radar_enu, 0.03)
    R = np.linalg.norm(sc.body_enu_m - radar_enu, axis=1)
    Ri = np.linalg.norm(img_body - radar_enu, axis=1)
    assert np.allclose(img_body[:, 2], 20.0 - sc.body_enu_m[:, 2])
    assert np.allclose(paths[0][1], 0.5 * (R + Ri)) and np.allclose(paths[1][1], 0.5 * (R + Ri))
    assert np.allclose(paths[2][1], Ri) and paths[2][3] == 2 and np.isclose(abs(paths[2][4]), 0.09)
