"""The radar processing chain on synthesised dwells: validation, stages, geometry."""

import numpy as np
import pytest
import scipy.signal

from common.config import RadarConfig, RadarDetectionSettings, load_site
from common.sensors import build_radar_geometry
from services.radar.chain import process_dwell
from services.radar.dwell_check import DwellError, check_dwell
from services.radar.gabor import GABOR_SIGMA_S, gabor_transform, stft_frames_power
from services.radar.microdoppler import blade_count_and_rate
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import Rotor, TargetParams, TargetState
from tests.conftest import SITES

SETTINGS = RadarDetectionSettings(min_snr_db=3.0, microdoppler_min_snr_db=10.0)


def _site_radar(site_file="demo.toml", rid="west-radar"):
    site = load_site(SITES / site_file)
    r = site.radar(rid)
    return site, r, build_radar_geometry(site, r)


def _heli(blades, L, rate, rcs=1.0):
    rotor = Rotor((0.0, 0.0, 0.1), (0.0, 0.0, 1.0), blades, L, rate, 0.7)
    return TargetParams("helicopter", 2 * L, 0.5, 0.2, (rotor,), body_rcs_m2=0.02 * rcs, blade_rcs_m2=0.004 * rcs)


def _dwell(r, g, states, seed=0, clutter=True):
    x = synthesize_dwell(r, g, states, 0.0, np.random.default_rng(seed), clutter=clutter)
    return dwell_message(r, g, x, 1_000_000_000, 1)


def _mid(st, dwell_s):
    return st.p_enu_m + st.v_enu_mps * dwell_s / 2


def test_malformed_dwells_are_rejected_with_a_reason():
    _, r, g = _site_radar()
    m = _dwell(r, g, [], clutter=False)
    x = np.frombuffer(m.samples, np.complex64).copy()
    x[100] = np.nan
    cases = {
        "nan_samples": m.model_copy(update={"samples": x.tobytes()}),
        "aliasing": m.model_copy(update={"chirp_interval_s": 2e-4}),  # 37 m/s unambiguous
        "bad_shape": m.model_copy(update={"shape": [3, 32, 64 * 64], "chirp_interval_s": 1e-3,
                                          "chirp_duration_s": 1e-3, "sample_rate_hz": 1e8}),
    }
    cases["aliasing_ramp"] = m.model_copy(update={"sample_rate_hz": 1.0e6})  # 64 samples outlast 32 us
    big = np.frombuffer(m.samples, np.complex64).copy()
    big[5] = 3e30
    cases["out_of_range"] = m.model_copy(update={"samples": big.tobytes()})
    for want, msg in cases.items():
        with pytest.raises(DwellError) as e:
            check_dwell(msg)
        assert e.value.reason == want.split("_ramp")[0], (want, e.value)
    assert check_dwell(m).samples.shape == (3, 2048, 64)


def test_batched_gabor_frames_equal_shorttimefft():
    sft = gabor_transform(25_000.0)
    rng = np.random.default_rng(0)
    x = (rng.standard_normal((2, 2048)) + 1j * rng.standard_normal((2, 2048))).astype(np.complex64)
    p0, p1 = sft.lower_border_end[1], sft.upper_border_begin(2048)[1]
    ref = sft.spectrogram(x, p0=p0, p1=p1, axis=-1)
    got = stft_frames_power(sft, x, p0, p1)
    assert got.shape == ref.shape
    assert np.allclose(got, ref, rtol=1e-4, atol=1e-4 * ref.max())
    # a Gaussian window (the Gabor transform) of the configured standard deviation
    assert np.allclose(sft.win, scipy.signal.windows.gaussian(sft.m_num, GABOR_SIGMA_S * 25_000.0))


def test_two_targets_at_different_ranges_give_two_signals():
    _, r, g = _site_radar()
    a = TargetState(1, _heli(2, 0.45, 30.0), 0.0, g.rae_to_enu(90.0, r.yaw_rad + 0.1, r.pitch_rad), np.array([3.0, -2.0, 0]))
    b = TargetState(2, _heli(3, 0.3, 35.0), 0.0, g.rae_to_enu(160.0, r.yaw_rad - 0.2, r.pitch_rad + 0.05),
                    np.array([-4.0, 1.0, 0.5]))
    res = process_dwell(check_dwell(_dwell(r, g, [a, b], seed=3)), SETTINGS, None)
    assert len(res.targets) == 2
    by_range = sorted(res.targets, key=lambda t: t.detection.range_m)
    dwell_s = r.waveform.dwell_s
    for t, st, flash, parity_odd in zip(by_range, (a, b), (60.0, 210.0), (False, True)):
        r_true = np.linalg.norm(_mid(st, dwell_s) - g.position_enu_m)
        assert abs(t.detection.range_m - r_true) <= r.waveform.range_bin_m
        assert t.features.flash_rate_hz == pytest.approx(flash, rel=0.03)
        assert (blade_count_and_rate("helicopter", t.features)[0] == 3) == parity_odd
        vr = g.radial_velocity_mps(_mid(st, dwell_s), st.v_enu_mps)[0]
        assert t.features.radial_velocity_mps == pytest.approx(vr, abs=0.3)


def test_range_and_angles_at_high_snr():
    _, r, g = _site_radar()
    rng = np.random.default_rng(11)
    for i in range(4):
        az, el = rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)
        st = TargetState(i, _heli(2, 0.4, 30.0), 0.0, g.rae_to_enu(rng.uniform(60, 220), r.yaw_rad + az,
                                                                    r.pitch_rad + el), rng.uniform(-5, 5, 3))
        res = process_dwell(check_dwell(_dwell(r, g, [st], seed=i)), SETTINGS, None, np.radians(90), np.radians(60))
        assert len(res.targets) == 1
        t = res.targets[0]
        true_r, true_az, true_el = g.enu_to_rae(_mid(st, r.waveform.dwell_s))[0]
        assert t.detection.snr_db > 15
        assert abs(t.detection.range_m - true_r) <= r.waveform.range_bin_m
        assert abs(np.degrees(np.angle(np.exp(1j * (t.direction.az_rad - true_az))))) < 2.0
        assert abs(np.degrees(t.direction.el_rad - true_el)) < 2.0
        # the position is the one the geometry gives, with a covariance that covers the error
        err = t.p_enu_m - _mid(st, r.waveform.dwell_s)
        assert float(err @ np.linalg.solve(t.cov_enu_m2, err)) < 30.0


def test_another_radar_with_other_parameters_works_from_metadata_alone():
    site, r, _ = _site_radar()
    lam = 299_792_458.0 / 77e9
    wf = {"carrier_hz": 77e9, "bandwidth_hz": 300e6, "chirp_duration_s": 5e-6, "chirp_interval_s": 6e-6,
              "sample_rate_hz": 12.8e6, "samples_per_chirp": 64, "chirps_per_dwell": 4096, "range_offset_m": 10.0,
              "rx_positions_m": [[0, 0], [lam / 2, 0], [lam, 0], [0, lam / 2]]}
    r77 = RadarConfig.model_validate({**r.model_dump(), "id": "r77", "waveform": wf})
    g = build_radar_geometry(site, r77)
    assert r77.waveform.range_bin_m == pytest.approx(299_792_458.0 / (2 * 300e6), rel=1e-9)
    st = TargetState(1, _heli(2, 0.3, 30.0, 0.05), 0.0, g.rae_to_enu(30.0, r.yaw_rad + 0.15, r.pitch_rad - 0.1),
                     np.array([2.0, 2.0, 0.0]))
    res = process_dwell(check_dwell(_dwell(r77, g, [st], seed=5)), SETTINGS, None)
    assert len(res.targets) == 1
    t = res.targets[0]
    true_r, true_az, true_el = g.enu_to_rae(_mid(st, r77.waveform.dwell_s))[0]
    assert abs(t.detection.range_m - true_r) <= r77.waveform.range_bin_m
    assert abs(np.degrees(t.direction.az_rad - true_az)) < 2.0 and abs(np.degrees(t.direction.el_rad - true_el)) < 2.0


def test_single_channel_falls_back_to_beam_pointing_and_beamwidth():
    site, r, _ = _site_radar()
    wf = {**r.waveform.model_dump(), "rx_positions_m": [[0.0, 0.0]]}
    r1 = RadarConfig.model_validate({**r.model_dump(), "id": "r1", "waveform": wf})
    g = build_radar_geometry(site, r1)
    st = TargetState(1, _heli(2, 0.4, 30.0), 0.0, g.rae_to_enu(100.0, r.yaw_rad + 0.1, r.pitch_rad), np.ones(3))
    t = process_dwell(check_dwell(_dwell(r1, g, [st])), SETTINGS, None, np.radians(90), np.radians(60)).targets[0]
    assert t.direction.az_rad == pytest.approx(r.yaw_rad, abs=1e-6)
    assert t.direction.el_std_rad == pytest.approx(np.radians(60) / np.sqrt(12), rel=0.01)


def test_below_the_microdoppler_snr_scores_are_uninformative():
    _, r, g = _site_radar()
    st = TargetState(1, _heli(2, 0.4, 30.0, 0.05), 0.0, g.rae_to_enu(200.0, r.yaw_rad, r.pitch_rad),
                     np.array([5.0, 5.0, 0.0]))
    res = process_dwell(check_dwell(_dwell(r, g, [st])), SETTINGS.model_copy(update={"microdoppler_min_snr_db": 40.0}),
                        None)
    assert len(res.targets) == 1
    t = res.targets[0]
    assert max(t.class_scores.values()) == pytest.approx(1 / 3)
    assert t.blade_count is None and t.rotation_rate_hz is None


def test_chain_survives_odd_but_valid_dwells():
    """Random layouts, waveforms, tones and all-zero dwells: checked or refused, never a crash."""
    from common.messages import RadarDwell
    from services.radar.report import to_message

    rng = np.random.default_rng(0)
    processed = 0
    for i in range(40):
        fc = float(10 ** rng.uniform(9, 10.4))
        ti = 299_792_458.0 / fc / 600 * rng.uniform(0.3, 0.95)  # just inside the 150 m/s rule
        tc = ti * rng.uniform(0.5, 1.0)
        M, N = int(rng.integers(1, 5)), int(rng.choice([8, 9, 33]))
        K = int(np.ceil(0.021 / ti)) + int(rng.integers(0, 50))
        fs = N / (tc * rng.uniform(0.5, 1.0))
        x = (rng.standard_normal((M, K, N)) + 1j * rng.standard_normal((M, K, N))).astype(np.complex64)
        if i % 3 == 0:
            x += (30 * np.exp(2j * np.pi * 0.3 * np.arange(N))[None, None, :]
                  * np.exp(2j * np.pi * 0.1 * np.arange(K))[None, :, None]).astype(np.complex64)
        if i % 7 == 0:
            x[:] = 0
        msg = RadarDwell(radar_id="r", stamp_ns=0, seq=i, carrier_hz=fc,
                         bandwidth_hz=float(10 ** rng.uniform(6.5, 9.5)), chirp_duration_s=tc,
                         chirp_interval_s=ti, sample_rate_hz=fs,
                         rx_positions_m=rng.uniform(-0.05, 0.05, (M, 2)).tolist(), shape=[M, K, N],
                         samples=x.tobytes(), noise_power_w=None if i % 2 else 2.0)
        try:
            d = check_dwell(msg)
        except DwellError as e:
            assert e.reason in ("aliasing", "bad_shape")
            continue
        res = process_dwell(d, SETTINGS, None)
        to_message("s", "r", d, res, 1.0)  # every report fits the wire schema
        processed += 1
    assert processed >= 30


def test_two_targets_in_one_range_bin_widen_the_angle_uncertainty_to_cover_the_blend():
    # two rotorcraft 1 m apart in range (3 m bins) but 20 deg apart in azimuth: one detection whose
    # angle is a blend of both; its covariance must say so (it used to claim ~0.2 deg)
    _, r, g = _site_radar()
    a = TargetState(1, _heli(2, 0.45, 30.0), 0.0, g.rae_to_enu(120.0, r.yaw_rad - 0.17, r.pitch_rad),
                    np.array([3.0, -2.0, 0]))
    b = TargetState(2, _heli(2, 0.45, 33.0), 0.0, g.rae_to_enu(121.0, r.yaw_rad + 0.17, r.pitch_rad),
                    np.array([-3.0, 2.0, 0]))
    alone = process_dwell(check_dwell(_dwell(r, g, [a], seed=5)), SETTINGS, None).targets
    both = process_dwell(check_dwell(_dwell(r, g, [a, b], seed=5)), SETTINGS, None).targets
    assert len(alone) == 1 and len(both) >= 1
    t = max(both, key=lambda t: t.detection.snr_db)
    mids = [_mid(s, r.waveform.dwell_s) for s in (a, b)]
    err = min((t.p_enu_m - m for m in mids), key=np.linalg.norm)
    assert np.linalg.norm(err) > 3.0  # the blend is off both targets (what the test is about)
    assert float(err @ np.linalg.solve(t.cov_enu_m2, err)) < 16.3  # chi2 3 dof, 99.9 %
    assert t.direction.az_std_rad > 5 * alone[0].direction.az_std_rad
    # one target alone keeps its thermal-noise uncertainty
    solo = alone[0]
    assert np.degrees(solo.direction.az_std_rad) < 0.5
