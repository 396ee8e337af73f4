"""Labelled simulated dwells -> features, for training and evaluating the classifier.

Offline tooling only (the agent never imports it). Each sample draws a radar (from the
given sites, or a random one: :mod:`services.radar_training.radars`), a class and its
physics from :func:`simulators.targets.draw_params` (birds of 0.3-1.2 m span, wingbeat
2-12 Hz, some gliding), a motion state (:data:`MOTIONS`: hover, drift, slow, cruise,
fast), a position inside the radar's range window and beam, an RCS scale (so the SNRs
span the classifier's whole working range) and, for most dwells, a ground-clutter scene
of buildings and wind-blown trees (:mod:`simulators.radar_clutter`, sometimes in the
target's own range bin), for some a second, weaker target in the same or a neighbouring
range bin (:data:`CROWD_PROBABILITY`) and a reflecting roof under the radar
(:data:`MULTIPATH_PROBABILITY`, :mod:`simulators.radar_multipath`), synthesises the dwell,
runs the chain and keeps the detection nearest the true range, with the truth beside it
and the raw micro-Doppler features (:attr:`Sample.raw`, so a feature vector can be rebuilt
without simulating again). Truth is used only to label and score, never by the chain.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from common.config import RadarConfig, SiteConfig
from common.radar_model import direction_cosines
from common.sensors import build_radar_geometry
from services.radar.chain import process_dwell
from services.radar.classifier import FEATURE_NAMES, feature_vector
from services.radar.dwell_check import check_dwell
from services.radar_training.radars import draw_radar
from simulators.radar_clutter import draw_clutter_scene
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.radar_multipath import Multipath
from simulators.targets import TargetState, draw_params

__all__ = ["CROWD_PROBABILITY", "MOTIONS", "MULTIPATH_PROBABILITY", "RCS_SCALE_DB", "Sample", "World", "draw_sample",
           "draw_world", "make_dataset", "raw_features", "true_flash_rates"]

CLASS_LIST = ("helicopter", "quadrotor", "bird")
RCS_SCALE_DB = (-15.0, 10.0)
# motion state -> speed range, m/s (birds do not hover: their slowest state is "slow")
MOTIONS = {"hover": (0.0, 0.0), "drift": (0.1, 0.5), "slow": (0.5, 3.0), "cruise": (3.0, 15.0), "fast": (15.0, 30.0)}
BIRD_MOTIONS = ("slow", "cruise", "fast")
SCENE_PROBABILITY = 0.7
GLIDE_PROBABILITY = 0.1
CROWD_PROBABILITY = 0.2  # a second target within two range bins, 3-15 dB weaker
CROWD_WEAKER_DB = (3.0, 15.0)
MULTIPATH_PROBABILITY = 0.3  # a roof 1-4 m under the radar, reflection coefficient 0.1-0.5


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
    motion: str = ""
    true_wingbeat_hz: float | None = None
    wingbeat_hz: float | None = None
    carrier_hz: float = 0.0
    channels: int = 0
    clutter_scene: bool = False
    crowd: str = ""  # "", or the second target's class (same or adjacent range bin)
    multipath: bool = False
    raw: dict = dataclasses.field(default_factory=dict)  # raw_features() of the detection


def raw_features(f) -> dict:
    """The scalar fields of a :class:`services.radar.microdoppler.MicroFeatures` (arrays left out)."""
    return {k: v for k, v in dataclasses.asdict(f).items() if not isinstance(v, np.ndarray)}


def _scaled(params, scale: float):
    return dataclasses.replace(params, body_rcs_m2=params.body_rcs_m2 * scale,
                               blade_rcs_m2=params.blade_rcs_m2 * scale)


def true_flash_rates(params) -> list[float]:
    """Flash rate of every main rotor (N Omega, 2 N Omega for odd N); [] for birds."""
    rotors = params.rotors[:1] if params.cls == "helicopter" else params.rotors
    return [r.blades * r.rate_hz * (2 if r.blades % 2 else 1) for r in rotors]


@dataclass
class World:
    """What one labelled scene holds: the radar's geometry, the target (first in ``states``),
    a second target, the clutter scene and the roof; truth only, never shown to the chain."""

    geom: object
    cls: str
    motion: str
    params: object
    states: list
    scene: object | None
    multipath: Multipath | None
    crowd: str


def draw_world(site: SiteConfig, radar: RadarConfig, rng: np.random.Generator, cls: str | None = None,
               rcs_scale_db: tuple[float, float] = RCS_SCALE_DB, motion: str | None = None,
               scene: bool | None = None, crowd_probability: float = CROWD_PROBABILITY,
               multipath_probability: float = MULTIPATH_PROBABILITY) -> World:
    """Draw a target in the radar's window and beam, a clutter scene, a second target and a roof."""
    geom = build_radar_geometry(site, radar)
    wf = radar.waveform
    cls = cls or CLASS_LIST[int(rng.integers(0, 3))]
    if motion is None:
        names = BIRD_MOTIONS if cls == "bird" else tuple(MOTIONS)
        motion = names[int(rng.integers(0, len(names)))]
    fixed = {"flap_rate_hz": 0.0} if cls == "bird" and rng.uniform() < GLIDE_PROBABILITY else {}
    params = _scaled(draw_params(cls, rng, **fixed), 10 ** (rng.uniform(*rcs_scale_db) / 10))
    n = wf.samples_per_chirp
    r = wf.range_offset_m + rng.uniform(4, n - 4) * wf.range_bin_m
    bw_az, bw_el = np.radians(radar.link.beamwidth_az_deg), np.radians(radar.link.beamwidth_el_deg)
    az_b, el_b = rng.uniform(-0.35, 0.35) * bw_az, rng.uniform(-0.35, 0.35) * bw_el
    u = direction_cosines(az_b, el_b) @ geom.R_enu_from_bore.T
    pos = geom.position_enu_m + r * u
    speed = rng.uniform(*MOTIONS[motion])
    hd = rng.uniform(0, 2 * np.pi)
    v = np.array([np.sin(hd), np.cos(hd), rng.uniform(-0.2, 0.2)]) * speed
    st = TargetState(int(rng.integers(0, 1000)), params, 0.0, pos, v, float(rng.uniform(0, 2 * np.pi)))
    scene = rng.uniform() < SCENE_PROBABILITY if scene is None else scene
    cs = None
    if scene:
        excl = None if rng.uniform() < 0.3 else (r - 3 * wf.range_bin_m, r + 3 * wf.range_bin_m)
        cs = draw_clutter_scene(radar, geom, rng, int(rng.integers(1, 6)), int(rng.integers(2, 10)),
                                exclude_range_m=excl)
    states = [st]
    crowd = ""
    if rng.uniform() < crowd_probability:
        crowd = CLASS_LIST[int(rng.integers(0, 3))]
        names = BIRD_MOTIONS if crowd == "bird" else tuple(MOTIONS)
        mo2 = names[int(rng.integers(0, len(names)))]
        weaker = 10 ** (-rng.uniform(*CROWD_WEAKER_DB) / 10)
        p2 = draw_params(crowd, rng)
        # as bright as the first target's body scale times the drawn ratio, whatever its class
        p2 = _scaled(p2, params.body_rcs_m2 / p2.body_rcs_m2 * weaker)
        r2 = r + rng.uniform(-2.0, 2.0) * wf.range_bin_m
        u2 = direction_cosines(rng.uniform(-0.35, 0.35) * bw_az, rng.uniform(-0.35, 0.35) * bw_el) @ geom.R_enu_from_bore.T
        hd2 = rng.uniform(0, 2 * np.pi)
        v2 = np.array([np.sin(hd2), np.cos(hd2), rng.uniform(-0.2, 0.2)]) * rng.uniform(*MOTIONS[mo2])
        states.append(TargetState(int(rng.integers(1000, 2000)), p2, 0.0, geom.position_enu_m + r2 * u2, v2,
                                  float(rng.uniform(0, 2 * np.pi))))
    mp = None
    if rng.uniform() < multipath_probability:
        mp = Multipath(float(geom.position_enu_m[2] - rng.uniform(1.0, 4.0)), float(rng.uniform(0.1, 0.5)))
    return World(geom, cls, motion, params, states, cs, mp, crowd)


def draw_sample(site: SiteConfig, radar: RadarConfig, rng: np.random.Generator, cls: str | None = None,
                rcs_scale_db: tuple[float, float] = RCS_SCALE_DB, motion: str | None = None,
                scene: bool | None = None, crowd_probability: float = CROWD_PROBABILITY,
                multipath_probability: float = MULTIPATH_PROBABILITY) -> Sample:
    """One labelled dwell: :func:`draw_world`, synthesise, run the chain, keep the detection at the target."""
    w = draw_world(site, radar, rng, cls, rcs_scale_db, motion, scene, crowd_probability, multipath_probability)
    geom, wf, cls, motion, params, states, cs, mp, crowd = (w.geom, radar.waveform, w.cls, w.motion, w.params,
                                                            w.states, w.scene, w.multipath, w.crowd)
    scene = cs is not None
    pos, v = states[0].p_enu_m, states[0].v_enu_mps
    x = synthesize_dwell(radar, geom, states, 0.0, rng, scene=cs, multipath=mp)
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
    extra = {"motion": motion, "true_wingbeat_hz": params.flap_rate_hz if cls == "bird" else None,
             "carrier_hz": wf.carrier_hz, "channels": len(wf.rx_positions_m), "clutter_scene": bool(scene),
             "crowd": crowd, "multipath": mp is not None}
    if best is None:
        return Sample(cls, radar.id, False, np.zeros(len(FEATURE_NAMES), np.float32), float("nan"), r_mid,
                      float("nan"), wf.range_bin_m, az_mid, el_mid, float("nan"), float("nan"), flashes, None,
                      vr, float("nan"), res.timings_ms, **extra)
    f = best.features
    return Sample(cls, radar.id, True, feature_vector(f, best.detection.snr_db), best.detection.snr_db, r_mid,
                  best.detection.range_m, wf.range_bin_m, az_mid, el_mid, best.direction.az_rad,
                  best.direction.el_rad, flashes, f.flash_rate_hz, vr, f.radial_velocity_mps, res.timings_ms,
                  wingbeat_hz=f.wingbeat_hz, raw={**raw_features(f), "snr_db": best.detection.snr_db,
                                                  "body_zero": best.body_at_zero_doppler}, **extra)


def make_dataset(radars: list[tuple[SiteConfig, RadarConfig]], n: int, seed: int, random_radars: float = 0.0,
                 motion: str | None = None, crowd_probability: float = CROWD_PROBABILITY,
                 multipath_probability: float = MULTIPATH_PROBABILITY) -> list[Sample]:
    """``n`` samples, classes balanced in turn, radars alternating.

    ``random_radars`` is the share of samples on a radar drawn by
    :func:`services.radar_training.radars.draw_radar` (like the listed one in turn).
    """
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        site, radar = radars[i % len(radars)]
        if random_radars > 0 and rng.uniform() < random_radars:
            radar = draw_radar(radar, rng)
        out.append(draw_sample(site, radar, rng, CLASS_LIST[(i // len(radars)) % 3], motion=motion,
                               crowd_probability=crowd_probability, multipath_probability=multipath_probability))
    return out
