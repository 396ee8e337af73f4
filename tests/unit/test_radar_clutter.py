"""Ground clutter (buildings, wind-blown trees) against hovering and slow targets."""

import numpy as np
import pytest

from common.config import RadarDetectionSettings, load_site
from common.sensors import build_radar_geometry
from services.radar.chain import process_dwell
from services.radar.classifier import DEFAULT_MODEL_PATH, Classifier
from services.radar.dwell_check import check_dwell
from services.radar.flash_comb import octave_check as _octave_check
from services.radar.range_profile import range_fft
from simulators.radar_clutter import ClutterScene, draw_clutter_scene
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import TargetState, draw_params
from tests.conftest import SITES

SETTINGS = RadarDetectionSettings(min_snr_db=3.0, microdoppler_min_snr_db=10.0)


def _radar():
    site = load_site(SITES / "demo.toml")
    r = site.radar("west-radar")
    return r, build_radar_geometry(site, r)


def _one(r, g, p_enu_m, rcs_m2, sway_mps=0.0, ac=0.0):
    return ClutterScene(np.atleast_2d(p_enu_m), np.array([rcs_m2]), np.array([0.4]), np.array([sway_mps]),
                        np.array([ac]))


def _bin(r, range_m):
    return round((range_m - r.waveform.range_offset_m) / r.waveform.range_bin_m)


def _doppler(r, g, scene, seed):
    x = synthesize_dwell(r, g, [], 0.0, np.random.default_rng(seed), clutter=False, noise=False, scene=scene)
    return range_fft(x)


def test_a_building_is_a_coherent_zero_doppler_line_and_a_tree_spreads_with_the_wind():
    r, g = _radar()
    p = g.rae_to_enu(120.0, r.yaw_rad, r.pitch_rad - 0.05)
    k = _bin(r, 120.0)
    f = np.fft.fftfreq(r.waveform.chirps_per_dwell, r.waveform.chirp_interval_s)
    X1, X2 = _doppler(r, g, _one(r, g, p, 10.0), 1), _doppler(r, g, _one(r, g, p, 10.0), 2)
    P = np.abs(np.fft.fft(X1[0, :, k])) ** 2
    assert P[0] > 0.999 * P.sum()  # all at zero Doppler
    assert np.allclose(X1[0, :, k], X2[0, :, k], rtol=1e-4)  # and the same from dwell to dwell
    sway, ac = 0.2, 0.4
    T1, T2 = _doppler(r, g, _one(r, g, p, 1.0, sway, ac), 1), _doppler(r, g, _one(r, g, p, 1.0, sway, ac), 2)
    P = np.abs(np.fft.fft(T1[0, :, k])) ** 2
    moving = P[1:].sum() / P.sum()
    assert 0.25 < moving < 0.55  # ac_fraction of the power away from zero
    f_rms = np.sqrt((P[1:] * f[1:] ** 2).sum() / P[1:].sum())
    assert f_rms == pytest.approx(2 * sway / r.waveform.wavelength_m, rel=0.25)  # 2 sigma_v / lambda
    assert not np.allclose(T1[0, :, k], T2[0, :, k])  # the sway is new in every dwell
    means = np.array([_doppler(r, g, _one(r, g, p, 1.0, 0.3, ac), s)[0, :, k].mean() for s in range(6)])
    change = np.mean(np.abs(means - means.mean()) ** 2) / np.abs(means.mean()) ** 2
    assert change < 0.6  # the trunk's echo stays from dwell to dwell (what a clutter map learns)


def test_still_clutter_is_not_reported_as_a_target():
    r, g = _radar()
    scene = draw_clutter_scene(r, g, np.random.default_rng(3), n_buildings=4, n_trees=10)
    cmap, n_targets, rejected = None, [], []
    for seed in range(3):
        x = synthesize_dwell(r, g, [], 0.0, np.random.default_rng(seed), scene=scene)
        res = process_dwell(check_dwell(dwell_message(r, g, x, 0, seed)), SETTINGS, None, clutter_map=cmap)
        cmap = res.clutter_map
        n_targets.append(len(res.targets))
        rejected.append(res.rejected_clutter)
    # 14 buildings and trees, 3 dwells: nearly every tree the CFAR finds is dropped as still
    # clutter (a strong tree can still show a spurious flash band and pass: issue 15, open)
    assert sum(n_targets) <= 2 and sum(rejected) >= 6, (n_targets, rejected)
    assert (cmap.count_n >= 3 - sum(1 for n in n_targets if n)).all()  # the scene is learned where nothing was found


def _quad_dwell(r, g, rng, speed_mps, range_m, scene, rcs_scale):
    params = draw_params("quadrotor", rng)
    import dataclasses

    params = dataclasses.replace(params, body_rcs_m2=params.body_rcs_m2 * rcs_scale,
                                 blade_rcs_m2=params.blade_rcs_m2 * rcs_scale)
    hd = rng.uniform(0, 2 * np.pi)
    st = TargetState(1, params, 0.0, g.rae_to_enu(range_m, r.yaw_rad + rng.uniform(-0.2, 0.2), r.pitch_rad),
                     speed_mps * np.array([np.sin(hd), np.cos(hd), 0.0]))
    x = synthesize_dwell(r, g, [st], 0.0, rng, scene=scene)
    return check_dwell(dwell_message(r, g, x, 0, 0)), float(g.radial_velocity_mps(st.p_enu_m, st.v_enu_mps)[0])


@pytest.mark.skipif(not DEFAULT_MODEL_PATH.is_file(), reason="no radar classifier model")
@pytest.mark.parametrize("speed_mps", [0.0, 0.3, 1.0, 3.0])
def test_hovering_and_slow_quadrotors_are_classified_with_clutter_present(speed_mps):
    r, g = _radar()
    clf = Classifier()
    rng = np.random.default_rng(int(speed_mps * 10) + 11)
    scene = draw_clutter_scene(r, g, rng, n_buildings=4, n_trees=8)
    right = n = vr_ok = 0
    for _ in range(80):  # until 4 dwells land in the 15-25 dB band
        range_m = float(rng.uniform(90, 190))
        dwell, vr = _quad_dwell(r, g, rng, speed_mps, range_m, scene, 10 ** rng.uniform(-2.0, 0.7))
        res = process_dwell(dwell, r.detection, clf)
        near = [t for t in res.targets if abs(t.detection.range_m - range_m) < 2 * r.waveform.range_bin_m]
        if not near:
            continue
        t = max(near, key=lambda t: t.detection.snr_db)
        if not 15.0 <= t.detection.snr_db <= 25.0:
            continue
        n += 1
        right += t.label == "quadrotor"
        vr_ok += abs(t.features.radial_velocity_mps - vr) < 0.6  # near 0, not at the band edge
        if n == 4:
            break
    assert n >= 3 and right >= n - 1 and vr_ok >= n - 1, (n, right, vr_ok)


def test_the_clutter_map_keeps_a_hovering_body_sharing_a_bin_with_a_building():
    # the building (1000x the drone's body) repeats from dwell to dwell; the ground patches are
    # off here: on this radar they are ~50 dB over the noise in every bin, beyond the map's 30 dB
    # (its reference never falls under 1e-3 of the neighbours' zero-Doppler power)
    r, g = _radar()
    range_m = 130.0
    building = _one(r, g, g.rae_to_enu(range_m + 0.4, r.yaw_rad + 0.1, r.pitch_rad - 0.08), 3.0)
    cmap = None
    for seed in range(3):  # the scene alone: learned
        x = synthesize_dwell(r, g, [], 0.0, np.random.default_rng(seed), clutter=False, scene=building)
        cmap = process_dwell(check_dwell(dwell_message(r, g, x, 0, seed)), SETTINGS, None, clutter_map=cmap).clutter_map
    rng = np.random.default_rng(5)
    params = draw_params("quadrotor", rng)
    st = TargetState(1, params, 0.0, g.rae_to_enu(range_m, r.yaw_rad, r.pitch_rad), np.zeros(3))
    x = synthesize_dwell(r, g, [st], 0.0, np.random.default_rng(9), clutter=False, scene=building)
    dwell = check_dwell(dwell_message(r, g, x, 0, 4))
    with_map = process_dwell(dwell, SETTINGS, None, clutter_map=cmap).targets
    without = process_dwell(dwell, SETTINGS, None).targets
    assert len(with_map) == 1 and len(without) == 1
    assert with_map[0].body_at_zero_doppler and not without[0].body_at_zero_doppler
    assert with_map[0].detection.snr_db > without[0].detection.snr_db + 6  # the body counts again
    assert abs(with_map[0].features.radial_velocity_mps) < 0.1


def test_a_flash_rate_one_octave_low_is_doubled_and_a_clean_one_kept():
    df = 1.0
    f = np.arange(0, 2000.0, df)
    mag = np.full(f.size, 0.01)
    for h in range(1, 9):  # a flash train at 200 Hz: lines at every multiple of 200 Hz
        mag[int(200 * h / df)] = 1.0 * 0.9 ** h
    rate, support = _octave_check(mag, df, 100.0, 1999.0)
    assert rate == pytest.approx(200.0) and support > 0.9
    rate, support = _octave_check(mag, df, 200.0, 1999.0)
    assert rate == pytest.approx(200.0) and support > 0.9
    mag[[int(100 * h) for h in (1, 3, 5, 7)]] = 0.9  # odd lines as strong: 100 Hz is the rate
    rate, _ = _octave_check(mag, df, 100.0, 1999.0)
    assert rate == pytest.approx(100.0)
