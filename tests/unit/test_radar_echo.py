"""Physics of the FMCW echo simulator (issue 3 "Done means", radar part)."""

import dataclasses

import numpy as np
import pytest

from common.config import load_site
from common.sensors import build_radar_geometry
from services.radar.detection import detect_targets, integrate, suppress_clutter
from services.radar.gabor import gabor_spectrogram
from services.radar.microdoppler import blade_count_and_rate, microdoppler_features
from services.radar.range_profile import range_fft
from simulators.radar_echo import noise_power_w, synthesize_dwell
from simulators.targets import Rotor, TargetParams, TargetState, draw_params
from tests.conftest import SITES


def _radar(site_file, rid):
    site = load_site(SITES / site_file)
    r = site.radar(rid)
    return r, build_radar_geometry(site, r)


def _body_only(rcs=0.01):
    return TargetParams("bird", 0.3, 0.1, 0.05, (), body_rcs_m2=rcs)


def _single_rotor_heli(blades, L, rate, rcs_scale=1.0):
    rotor = Rotor((0.0, 0.0, 0.1), (0.0, 0.0, 1.0), blades, L, rate, 0.3)
    return TargetParams("helicopter", 2 * L, 0.5, 0.2, (rotor,), body_rcs_m2=0.02 * rcs_scale,
                        blade_rcs_m2=0.004 * rcs_scale)


def _on_boresight(radar, geom, range_m, az_off=0.0, el_off=0.0):
    return geom.rae_to_enu(range_m, radar.yaw_rad + az_off, radar.pitch_rad + el_off)


def test_range_fft_peak_at_true_range_bin():
    radar, geom = _radar("demo.toml", "west-radar")
    wf = radar.waveform
    for r_true in (57.0, 101.3, 190.0):
        p = _on_boresight(radar, geom, r_true)
        u = (p - geom.position_enu_m) / r_true
        st = TargetState(1, _body_only(), 0.0, p, 5.0 * u)  # receding 5 m/s
        x = synthesize_dwell(radar, geom, [st], 0.0, np.random.default_rng(0), clutter=False, noise=False)
        prof = integrate(range_fft(x))
        r_mid = r_true + 5.0 * wf.dwell_s / 2
        assert int(np.argmax(prof)) == round((r_mid - wf.range_offset_m) / wf.range_bin_m)


@pytest.mark.parametrize("blades,L,rate", [(2, 0.5, 25.0), (3, 0.35, 38.0)])
def test_spectrogram_max_tip_doppler_matches_chen_model(blades, L, rate):
    radar, geom = _radar("paper.toml", "rad0")
    p = _on_boresight(radar, geom, 5.0)
    st = TargetState(1, _single_rotor_heli(blades, L, rate, 100.0), 0.0, p, np.zeros(3))
    x = synthesize_dwell(radar, geom, [st], 0.0, np.random.default_rng(1), clutter=False)
    X = suppress_clutter(range_fft(x))
    k = int(np.argmax(integrate(X)))
    xs = X[0, :, k - 1: k + 2]
    noise = noise_power_w(radar) * float(np.sum(np.hanning(x.shape[2]) ** 2))
    spec = gabor_spectrogram(xs, 1 / radar.waveform.chirp_interval_s, noise)
    beta = geom.enu_to_rae(p)[0, 2]  # LOS elevation above the (horizontal) rotor plane
    f = microdoppler_features(xs, spec, 1 / radar.waveform.chirp_interval_s, radar.waveform.wavelength_m,
                              noise, beta)
    expected_hz = 2 * (2 * np.pi * rate * L) * np.cos(beta) / radar.waveform.wavelength_m
    assert abs(f.tip_doppler_hz - expected_hz) / expected_hz < 0.05


@pytest.mark.parametrize("blades,rate,flash", [(2, 30.0, 60.0), (3, 25.0, 150.0), (2, 38.0, 76.0)])
def test_blade_flashes_repeat_at_n_omega_or_2n_omega_for_odd_n(blades, rate, flash):
    radar, geom = _radar("paper.toml", "rad0")
    p = _on_boresight(radar, geom, 5.0)
    st = TargetState(1, _single_rotor_heli(blades, 0.3, rate, 100.0), 0.0, p, np.zeros(3))
    x = synthesize_dwell(radar, geom, [st], 0.0, np.random.default_rng(2), clutter=False)
    X = suppress_clutter(range_fft(x))
    k = int(np.argmax(integrate(X)))
    xs = X[0, :, k: k + 1]
    prf = 1 / radar.waveform.chirp_interval_s
    noise = noise_power_w(radar) * float(np.sum(np.hanning(x.shape[2]) ** 2))
    spec = gabor_spectrogram(xs, prf, noise)
    # flash envelope: energy away from the body line in each frame; its strongest period
    band = np.abs(spec.f_hz) > 2000
    env = spec.normalised[band].sum(axis=0)
    env = env - env.mean()
    hop = spec.t_s[1] - spec.t_s[0]
    E = np.abs(np.fft.rfft(env * np.hanning(env.size), n=1 << 16))
    fr = np.fft.rfftfreq(1 << 16, hop)
    sel = (fr > 20) & (fr < 0.6 * flash * 2.5)
    measured = fr[sel][np.argmax(E[sel])]
    assert abs(measured - flash) / flash < 0.03
    # and the chain's cepstrum-based estimate agrees
    f = microdoppler_features(xs, spec, prf, radar.waveform.wavelength_m, noise, 0.5)
    assert f.flash_rate_hz is not None and abs(f.flash_rate_hz - flash) / flash < 0.03
    assert (blade_count_and_rate("helicopter", f)[0] == 3) == (blades % 2 == 1)
    assert blade_count_and_rate("helicopter", f)[1] == pytest.approx(rate, rel=0.03)


def test_snr_falls_12_db_when_range_doubles():
    radar, geom = _radar("demo.toml", "west-radar")
    snrs = []
    for r in (60.0, 120.0):
        p = _on_boresight(radar, geom, r)
        u = (p - geom.position_enu_m) / r
        st = TargetState(1, _body_only(0.02), 0.0, p, -6.0 * u)
        x = synthesize_dwell(radar, geom, [st], 0.0, np.random.default_rng(3), clutter=False)
        X = suppress_clutter(range_fft(x))
        axis = radar.waveform.range_offset_m + np.arange(x.shape[2]) * radar.waveform.range_bin_m
        d = detect_targets(integrate(X), axis, guard=2, train=8, pfa=1e-5, looks=x.shape[0] * x.shape[1],
                           min_snr_db=0.0, max_targets=1,
                           known_noise=noise_power_w(radar) * float(np.sum(np.hanning(x.shape[2] + 1)[:-1] ** 2)))
        snrs.append(d[0].snr_db)
    assert abs((snrs[0] - snrs[1]) - 12.04) < 1.0


def test_received_noise_level_matches_thermal_noise():
    radar, geom = _radar("demo.toml", "west-radar")
    x = synthesize_dwell(radar, geom, [], 0.0, np.random.default_rng(4), clutter=False)
    assert abs(np.mean(np.abs(x) ** 2) / noise_power_w(radar) - 1) < 0.02


def test_deterministic_for_a_seed():
    radar, geom = _radar("demo.toml", "west-radar")
    rng = np.random.default_rng(9)
    st = TargetState(1, draw_params("quadrotor", rng), 0.0, _on_boresight(radar, geom, 100.0), np.ones(3))
    a = synthesize_dwell(radar, geom, [st], 0.0, np.random.default_rng(5))
    b = synthesize_dwell(radar, geom, [st], 0.0, np.random.default_rng(5))
    c = synthesize_dwell(radar, geom, [st], 0.0, np.random.default_rng(6))
    assert a.dtype == np.complex64 and a.shape == (3, 2048, 64)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_receive_layout_sets_the_channel_phases():
    radar, geom = _radar("demo.toml", "west-radar")
    az_off, el_off = 0.2, -0.1
    p = _on_boresight(radar, geom, 100.0, az_off, el_off)
    st = TargetState(1, _body_only(), 0.0, p, np.zeros(3))
    x = synthesize_dwell(radar, geom, [st], 0.0, np.random.default_rng(0), clutter=False, noise=False)
    _, az_b, el_b = geom.enu_to_boresight(p)[0]
    u = np.array([np.sin(az_b) * np.cos(el_b), np.sin(el_b)])
    rx = np.asarray(radar.waveform.rx_positions_m)
    expected = 2 * np.pi * (rx @ u) / radar.waveform.wavelength_m
    measured = np.angle(x[:, 0, 0] * np.conj(x[0, 0, 0]))
    assert np.allclose(np.angle(np.exp(1j * (measured - (expected - expected[0])))), 0, atol=1e-3)


def test_ground_clutter_sits_at_zero_doppler_and_is_removed():
    radar, geom = _radar("demo.toml", "west-radar")
    x = synthesize_dwell(radar, geom, [], 0.0, np.random.default_rng(7), clutter=True)
    X = range_fft(x)
    raw, clean = integrate(X), integrate(suppress_clutter(X))
    assert 10 * np.log10(raw.max() / np.median(clean)) > 20  # strong clutter in the raw profile
    assert 10 * np.log10(clean.max() / np.median(clean)) < 3  # gone after the zero-Doppler notch
    params = dataclasses.replace(_body_only())
    assert params.rotors == ()


def test_an_airplane_is_a_rigid_body_to_the_radar():
    """No rotors, no flapping wings: one body scatterer, so no micro-Doppler around its line."""
    from simulators.radar_scatterers import target_scatterers

    rng = np.random.default_rng(0)
    spans = []
    for _ in range(50):
        p = draw_params("airplane", rng)
        spans.append(p.wing_span_m)
        assert p.rotors == () and p.flap_rate_hz == 0.0 and 0.85 <= p.body_length_m / p.wing_span_m <= 1.05
        assert 2.0 <= p.body_rcs_m2 <= 2.0 * 3.6 ** 2
    assert 10.0 <= min(spans) and max(spans) <= 36.0
    st = TargetState(1, p, 0.0, np.array([0.0, 2000.0, 1000.0]), np.array([150.0, 0.0, 0.0]), 1.0)
    sc = target_scatterers(st, np.linspace(0.0, 0.05, 64))
    assert sc.line_start_enu_m.shape[0] == 0 and sc.point_rcs_m2.tolist() == [p.body_rcs_m2]
    np.testing.assert_allclose(sc.body_enu_m[-1] - sc.body_enu_m[0], [150.0 * 0.05, 0, 0])
