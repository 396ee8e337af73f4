"""Labelled simulated dwells -> features, for training and evaluating the classifier.

Offline tooling only (the agent never imports it). Each sample draws a radar (from the
given sites), a class and its physics from :func:`simulators.targets.draw_params`, a
position inside the radar's range window and beam, a velocity and an RCS scale (so the
SNRs span the classifier's whole working range), synthesises the dwell, runs the chain
and keeps the detection nearest the true range, with the truth beside it. Truth is used
only to label and score, never by the chain.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from common.config import RadarConfig, SiteConfig
from common.sensors import build_radar_geometry
from services.radar.chain import process_dwell
from services.radar.classifier import FEATURE_NAMES, feature_vector
from services.radar.dwell_check import check_dwell
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import TargetState, draw_params

__all__ = ["RCS_SCALE_DB", "Sample", "draw_sample", "make_dataset"]

CLASS_LIST = ("helicopter", "quadrotor", "bird")
RCS_SCALE_DB = (-15.0, 10.0)


@dataclass
class Sample:
    cls: str
    radar_id: str
    detected: bool
    features: np.ndarray
    snr_db: float
    true_range_m: float
    range_m: float
    range_bin_m: float
    true_az_rad: float
    true_el_rad: float
    az_rad: float
    el_rad: float
    true_flash_hz: list[float]
    flash_hz: float | None
    true_vr_mps: float
    vr_mps: float
    timings_ms: dict


def _scaled(params, scale: float):
    return dataclasses.replace(params, body_rcs_m2=params.body_rcs_m2 * scale,
                               blade_rcs_m2=params.blade_rcs_m2 * scale)


def true_flash_rates(params) -> list[float]:
    """Flash rate of every main rotor (N Omega, 2 N Omega for odd N); [] for birds."""
    rotors = params.rotors[:1] if params.cls == "helicopter" else params.rotors
    return [r.blades * r.rate_hz * (2 if r.blades % 2 else 1) for r in rotors]


def draw_sample(site: SiteConfig, radar: RadarConfig, rng: np.random.Generator, cls: str | None = None,
                rcs_scale_db: tuple[float, float] = RCS_SCALE_DB) -> Sample:
    geom = build_radar_geometry(site, radar)
    wf = radar.waveform
    cls = cls or CLASS_LIST[int(rng.integers(0, 3))]
    params = _scaled(draw_params(cls, rng), 10 ** (rng.uniform(*rcs_scale_db) / 10))
    n = wf.samples_per_chirp
    r = wf.range_offset_m + rng.uniform(4, n - 4) * wf.range_bin_m
    bw_az, bw_el = np.radians(radar.link.beamwidth_az_deg), np.radians(radar.link.beamwidth_el_deg)
    az_b, el_b = rng.uniform(-0.35, 0.35) * bw_az, rng.uniform(-0.35, 0.35) * bw_el
    from common.radar_model import direction_cosines
    u = direction_cosines(az_b, el_b) @ geom.R_enu_from_bore.T
    pos = geom.position_enu_m + r * u
    speed = rng.uniform(0.0, 15.0) if cls != "bird" else rng.uniform(3.0, 15.0)
    hd = rng.uniform(0, 2 * np.pi)
    v = np.array([np.sin(hd), np.cos(hd), rng.uniform(-0.2, 0.2)]) * speed
    st = TargetState(int(rng.integers(0, 1000)), params, 0.0, pos, v, float(rng.uniform(0, 2 * np.pi)))
    x = synthesize_dwell(radar, geom, [st], 0.0, rng)
    dwell = check_dwell(dwell_message(radar, geom, x, 0, 0))
    res = process_dwell(dwell, radar.detection, None, np.radians(radar.link.beamwidth_az_deg),
                        np.radians(radar.link.beamwidth_el_deg))
    mid = pos + v * 0.5 * wf.dwell_s
    r_mid, az_mid, el_mid = geom.enu_to_rae(mid)[0]
    vr = float(geom.radial_velocity_mps(mid, v)[0])
    best = None
    for t in res.targets:
        if abs(t.detection.range_m - r_mid) <= 2.5 * wf.range_bin_m and (
                best is None or t.detection.snr_db > best.detection.snr_db):
            best = t
    flashes = true_flash_rates(params)
    if best is None:
        return Sample(cls, radar.id, False, np.zeros(len(FEATURE_NAMES), np.float32), float("nan"), r_mid,
                      float("nan"), wf.range_bin_m, az_mid, el_mid, float("nan"), float("nan"), flashes, None,
                      vr, float("nan"), res.timings_ms)
    f = best.features
    return Sample(cls, radar.id, True, feature_vector(f, best.detection.snr_db), best.detection.snr_db, r_mid,
                  best.detection.range_m, wf.range_bin_m, az_mid, el_mid, best.direction.az_rad,
                  best.direction.el_rad, flashes, f.flash_rate_hz, vr, f.radial_velocity_mps, res.timings_ms)


def make_dataset(radars: list[tuple[SiteConfig, RadarConfig]], n: int, seed: int) -> list[Sample]:
    """``n`` samples, classes balanced in turn, radars alternating."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        site, radar = radars[i % len(radars)]
        out.append(draw_sample(site, radar, rng, CLASS_LIST[(i // len(radars)) % 3]))
    return out
