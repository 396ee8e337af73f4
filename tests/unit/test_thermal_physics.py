"""Thermal physics and the microbolometer core: Planck band radiance, sky, atmosphere, AGC."""

from __future__ import annotations

import numpy as np
import pytest

from simulators.environment import Environment
from simulators.thermal_physics import (
    band_radiance_w_m2sr,
    brightness_temperature_k,
    d_radiance_d_t,
    thermal_conditions,
)
from simulators.thermal_sensor import AgcSettings, agc_8bit, camera_seed, sensor_pattern

SIGMA_SB = 5.670374e-8  # W m^-2 K^-4


def test_band_radiance_is_planck_over_8_to_14_um():
    # the 8-14 um band holds 37.6 % of a 300 K black body's exitance (integrated numerically here
    # from Planck's law with 20 000 wavelengths, independently of the module's table)
    lam = np.linspace(8e-6, 14e-6, 20_000)
    spec = 1.191042e-16 / lam ** 5 / np.expm1(1.438777e-2 / (lam * 300.0))
    assert band_radiance_w_m2sr(300.0) == pytest.approx(np.trapezoid(spec, lam), rel=1e-4)
    assert band_radiance_w_m2sr(300.0) / (SIGMA_SB * 300.0 ** 4 / np.pi) == pytest.approx(0.376, abs=0.005)
    t = np.array([230.0, 283.0, 300.0, 350.0, 600.0])
    assert brightness_temperature_k(band_radiance_w_m2sr(t)) == pytest.approx(t, abs=0.01)  # round trip
    assert d_radiance_d_t(300.0) == pytest.approx((band_radiance_w_m2sr(301) - band_radiance_w_m2sr(299)) / 2,
                                                  rel=1e-3)


def test_clear_sky_is_coldest_overhead_and_colder_than_the_ground_everywhere():
    for light in ("day", "night"):
        cond = thermal_conditions(Environment.preset(light))
        el = np.radians([90.0, 30.0, 10.0, 2.0])
        t_sky = brightness_temperature_k(cond.sky_radiance_w_m2sr(el))
        assert np.all(np.diff(t_sky) > 0)
        assert cond.air_k - t_sky[0] == pytest.approx(47.0, abs=8.0)  # clear zenith: tens of kelvin colder
        assert cond.air_k - t_sky[2] == pytest.approx(20.0, abs=6.0)
        assert t_sky[-1] < float(cond.surface_k(0.8, sky_view=1.0))  # the horizon sky is colder than the ground


def test_haze_and_rain_attenuate_more_and_warm_the_sky():
    conds = [thermal_conditions(Environment(10_000.0, w)) for w in ("clear", "haze", "rain")]
    tau = [float(c.transmission(1000.0)) for c in conds]
    sky = [float(c.sky_radiance_w_m2sr(np.radians(45.0))) for c in conds]
    assert 1.0 > tau[0] > tau[1] > tau[2] > 0.3 and tau[0] > 0.9
    assert sky[0] < sky[1] < sky[2]
    vis = Environment(10_000.0, "haze").transmission(1000.0)
    assert tau[1] > 3 * vis  # thermal sees through the haze that blinds a visible camera


def test_day_warms_sunlit_ground_and_shells_not_vegetation_much():
    day, night = thermal_conditions(Environment.preset("day")), thermal_conditions(Environment.preset("night"))
    assert day.daylight == 1.0 and night.daylight == 0.0
    road_rise = float(day.surface_k(0.9)) - day.air_k
    grass_rise = float(day.surface_k(0.9, vegetation=True)) - day.air_k
    assert road_rise > 10.0 and 0.0 < grass_rise < 4.0
    assert float(night.surface_k(0.9, sky_view=1.0)) < night.air_k  # radiative cooling at night


def test_agc_caps_its_gain_on_a_uniform_scene_and_saturates_hot_targets():
    rng = np.random.default_rng(0)
    flat = 20.0 + 0.05 * rng.standard_normal((256, 320)).astype(np.float32)  # 50 mK of noise, nothing else
    out = agc_8bit(flat, AgcSettings(detail_gain=0.0))
    assert out.astype(float).std() == pytest.approx(0.05 * 40.0, rel=0.25)  # at most 40 levels per kelvin
    scene = flat.copy()
    scene[100:104, 100:104] += 30.0  # a small hot target
    scene[:, :160] += 3.0  # a warmer half
    out = agc_8bit(scene).astype(float)
    assert out[100:104, 100:104].min() >= 250  # hot targets saturate in the headroom
    assert out[:, 170:].mean() + 40 < out[:, :150].mean()  # warmer is brighter (white hot)
    assert 10 < np.percentile(out, 5) and np.percentile(out, 95) < 245  # the bulk keeps off the ends


def test_fixed_pattern_is_per_camera_and_stable():
    a = sensor_pattern((320, 256), camera_seed(b"camera a"))
    b = sensor_pattern((320, 256), camera_seed(b"camera b"))
    again = sensor_pattern((320, 256), camera_seed(b"camera a"))
    assert np.array_equal(a.offset_k, again.offset_k) and not np.array_equal(a.offset_k, b.offset_k)
    assert a.offset_k.std() == pytest.approx(0.05, rel=0.2)  # 40 mK per pixel and 30 mK per column
    assert a.vignette.max() == pytest.approx(1.0, abs=1e-3) and a.vignette.min() == pytest.approx(0.88, abs=0.01)
