"""A hovering target over dwells: the ground a clutter map can learn, the map's hold, a tree beside it."""

import dataclasses

import numpy as np

from common.config import load_site
from common.sensors import build_radar_geometry
from services.radar.chain import process_dwell
from services.radar.classifier import DEFAULT_MODEL_PATH, Classifier
from services.radar.clutter_map import HOLD_DWELLS, map_key, update_clutter_map
from services.radar.dwell_check import check_dwell
from simulators.radar_clutter import ClutterScene
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import TargetState, draw_params
from tests.conftest import SITES


def _radar():
    site = load_site(SITES / "demo.toml")
    r = site.radar("west-radar")
    return r, build_radar_geometry(site, r)


def _hovering_quad(r, g, range_m: float, body_scale: float, blade_scale: float) -> TargetState:
    p = draw_params("quadrotor", np.random.default_rng(5))
    p = dataclasses.replace(p, body_rcs_m2=p.body_rcs_m2 * body_scale, blade_rcs_m2=p.blade_rcs_m2 * blade_scale)
    return TargetState(1, p, 0.0, g.rae_to_enu(range_m, r.yaw_rad, r.pitch_rad), np.zeros(3))


def _track(r, g, states, n, scene=None, clutter=True):
    """n dwells at 1.5 Hz through the chain, the map carried; each dwell's targets and the last map."""
    clf = Classifier() if DEFAULT_MODEL_PATH.is_file() else None
    cmap, out = None, []
    for i in range(n):
        x = synthesize_dwell(r, g, states, i / 1.5, np.random.default_rng(100 + i), clutter=clutter, scene=scene)
        res = process_dwell(check_dwell(dwell_message(r, g, x, 0, i)), r.detection, clf, clutter_map=cmap)
        cmap = res.clutter_map
        out.append(res.targets)
    return out, cmap


def test_the_ground_under_a_fixed_radar_is_the_same_in_every_dwell():
    r, g = _radar()
    x1 = synthesize_dwell(r, g, [], 0.0, np.random.default_rng(1), noise=False)
    x2 = synthesize_dwell(r, g, [], 2.0, np.random.default_rng(2), noise=False)
    assert np.abs(x1).max() > 0
    assert np.allclose(x1, x2, rtol=1e-5, atol=1e-6 * np.abs(x1).max())  # what a clutter map can learn


def test_a_bin_where_a_target_was_reported_is_not_learned_until_its_hold_ends():
    M, N = 2, 32
    key = map_key((M, 8, N), 0.03, 3.0, 40.0, (0.0, 0.0, 10.0))
    rng = np.random.default_rng(0)
    static = (rng.standard_normal((M, N)) + 1j * rng.standard_normal((M, N))).astype(np.complex64)
    cmap = update_clutter_map(None, key, static, np.zeros(N), [10])  # a target at bin 10
    assert (cmap.count_n[8:13] == 0).all() and (cmap.count_n[:8] == 1).all()
    for i in range(HOLD_DWELLS):  # then missed in every dwell: still held for HOLD_DWELLS dwells
        cmap = update_clutter_map(cmap, key, static, np.zeros(N), [])
        assert (cmap.count_n[8:13] == 0).all(), i
    cmap = update_clutter_map(cmap, key, static, np.zeros(N), [])
    assert (cmap.count_n[8:13] == 1).all()


def test_a_hovering_quadrotor_three_bins_from_a_swaying_tree_is_found():
    r, g = _radar()
    st = _hovering_quad(r, g, 130.0, 0.3, 0.3)
    tree = ClutterScene(np.atleast_2d(g.rae_to_enu(130.0 + 3 * r.waveform.range_bin_m, r.yaw_rad + 0.2,
                                                   r.pitch_rad - 0.1)),
                        np.array([30.0]), np.array([0.4]), np.array([0.2]), np.array([0.4]))  # 50 dB over the drone
    tracks, _ = _track(r, g, [st], 2, scene=tree)
    for targets in tracks:  # the tree's sway used to hide it from the CFAR (not a local maximum)
        near = [t for t in targets if abs(t.detection.range_m - 130.0) < 1.5 * r.waveform.range_bin_m]
        assert len(near) == 1, targets
        assert near[0].label == "quadrotor" or not DEFAULT_MODEL_PATH.is_file()
