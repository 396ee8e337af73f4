"""Detection-level synthetic sensors for the city simulation, and the targets they see.

Where a real camera agent (ONNX detector + DeepSORT) and radar agent (dwell DSP) per
sensor would not fit on two cores, each sensor is replaced by what its agent would
publish: ``CameraDetections`` / ``RadarDetections`` built from the true target positions
through the same forward models fusion uses (:mod:`common.sensors`: the pinhole camera
with its pose; the radar geometry), with detection probability, centre noise, range and
angle noise, and class scores that favour the true class. No images, no dwells.

Targets (:class:`CityTargets`) fly straight at constant altitude and speed, reflecting
off the area's edges (so they cross cell borders again and again); positions are a pure
function of time and the seed, so the evaluator can recompute the truth without any agent
reading it. Units: metres, seconds, ENU; stamps ns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.config import SiteConfig
from common.messages import (
    CLASSES,
    CameraDetection,
    CameraDetections,
    RadarDetection,
    RadarDetections,
)
from common.sensors import build_cameras, build_radars

__all__ = ["CityTargets", "DetectionSensors", "SensorNoise"]

UAV_LABELS = ("quadrotor", "helicopter", "bird")


@dataclass(frozen=True)
class SensorNoise:
    p_detect: float = 0.9
    camera_max_range_m: float = 450.0
    span_m: float = 0.6              # target size for the box, metres
    true_score: tuple[float, float] = (0.6, 0.9)
    range_std_m: float = 1.5
    angle_std_rad: float = 0.01
    radar_min_range_m: float = 40.0


class CityTargets:
    """``n`` targets over the box ``lo_enu_m``..``hi_enu_m`` (x, y), altitudes ``alt_m``, speeds ``speed_mps``."""

    def __init__(self, rng: np.random.Generator, n: int, lo_enu_m, hi_enu_m, alt_m=(40.0, 150.0),
                 speed_mps=(8.0, 20.0)):
        self.lo = np.asarray(lo_enu_m, float)
        self.hi = np.asarray(hi_enu_m, float)
        self.p0 = np.column_stack([rng.uniform(self.lo[0], self.hi[0], n), rng.uniform(self.lo[1], self.hi[1], n),
                                   rng.uniform(*alt_m, n)])
        heading = rng.uniform(0, 2 * np.pi, n)
        speed = rng.uniform(*speed_mps, n)
        self.v = np.column_stack([speed * np.sin(heading), speed * np.cos(heading), np.zeros(n)])
        self.labels = [UAV_LABELS[i] for i in rng.integers(0, len(UAV_LABELS), n)]
        self.ids = list(range(n))

    @classmethod
    def fixed(cls, p0_enu_m, v_enu_mps, labels: list[str], lo_enu_m, hi_enu_m) -> CityTargets:
        """Targets with given start positions (n, 3) and velocities (n, 3) (tests: a border crossing)."""
        t = cls(np.random.default_rng(0), 0, lo_enu_m, hi_enu_m)
        t.p0, t.v = np.asarray(p0_enu_m, float).reshape(-1, 3), np.asarray(v_enu_mps, float).reshape(-1, 3)
        t.labels, t.ids = list(labels), list(range(len(labels)))
        return t

    def positions(self, t_s: float) -> np.ndarray:
        """(n, 3) ENU positions at ``t_s`` seconds from the start (reflected at the box edges)."""
        p = self.p0 + self.v * t_s
        out = p.copy()
        for k in (0, 1):
            span = self.hi[k] - self.lo[k]
            u = np.mod(p[:, k] - self.lo[k], 2 * span)
            out[:, k] = self.lo[k] + np.where(u > span, 2 * span - u, u)
        return out

    def velocities(self, t_s: float, dt_s: float = 0.05) -> np.ndarray:
        return (self.positions(t_s + dt_s) - self.positions(t_s - dt_s)) / (2 * dt_s)


def _scores(rng: np.random.Generator, label: str, noise: SensorNoise) -> dict[str, float]:
    top = float(rng.uniform(*noise.true_score))
    rest = (1.0 - top) / (len(CLASSES) - 1)
    return {c: (top if c == label else rest) for c in CLASSES}


class DetectionSensors:
    """Builds each sensor's message from the truth (one forward model with fusion)."""

    def __init__(self, site: SiteConfig, rng: np.random.Generator, noise: SensorNoise = SensorNoise()):
        self.site = site
        self.rng = rng
        self.noise = noise
        self.cameras = build_cameras(site)
        self.radars = build_radars(site)
        self.camera_cfg = {c.id: c for c in site.cameras}
        self.radar_cfg = {r.id: r for r in site.radars}
        self.max_range_m = {r.id: r.waveform.range_offset_m + r.waveform.range_bin_m * r.waveform.samples_per_chirp
                            for r in site.radars}

    def camera(self, cam_id: str, stamp_ns: int, seq: int, P: np.ndarray, labels: list[str]) -> CameraDetections:
        cam, cfg, nz, rng = self.cameras[cam_id], self.camera_cfg[cam_id], self.noise, self.rng
        w, h = cfg.image_size_px
        rng_m = np.linalg.norm(P - cam.position_enu_m, axis=1)
        near = np.nonzero(rng_m <= nz.camera_max_range_m)[0]
        uv = np.zeros((len(P), 2))
        seen = np.zeros(len(P), bool)
        if len(near):
            uv[near], front = cam.project(P[near])  # one projection: in_view would project again
            seen[near] = front & (uv[near, 0] >= 2) & (uv[near, 0] < w - 2) & (uv[near, 1] >= 2) & (uv[near, 1] < h - 2)
        dets = []
        for i in np.nonzero(seen)[0]:
            if rng.random() > nz.p_detect:
                continue
            u, v = uv[i] + rng.normal(0.0, cfg.pixel_noise_px, 2)
            if not (0 <= u < w and 0 <= v < h):
                continue
            s = max(2.0, cam.focal_px * nz.span_m / rng_m[i])
            scores = _scores(rng, labels[i], nz)
            box = [max(u - s / 2, 0.0), max(v - s / 2, 0.0), min(u + s / 2, w - 1.0), min(v + s / 2, h - 1.0)]
            dets.append(CameraDetection(bbox_px=box, center_uv_px=[u, v],
                                        class_scores=scores, score=max(scores.values())))
        return CameraDetections(site=self.site.site.name, rooftop=cfg.rooftop, camera_id=cam_id, stamp_ns=stamp_ns,
                                seq=seq, image_size_px=[w, h], detections=dets)

    def radar(self, radar_id: str, stamp_ns: int, seq: int, P: np.ndarray, V: np.ndarray,
              labels: list[str]) -> RadarDetections:
        geo, cfg, nz, rng = self.radars[radar_id], self.radar_cfg[radar_id], self.noise, self.rng
        bore = geo.enu_to_boresight(P)
        rae = geo.enu_to_rae(P)
        seen = ((bore[:, 0] <= self.max_range_m[radar_id]) & (bore[:, 0] >= nz.radar_min_range_m)
                & (np.abs(bore[:, 1]) <= np.radians(cfg.link.beamwidth_az_deg) / 2)
                & (np.abs(bore[:, 2]) <= np.radians(cfg.link.beamwidth_el_deg) / 2))
        dets = []
        for i in np.nonzero(seen)[0]:
            if rng.random() > nz.p_detect:
                continue
            r = rae[i, 0] + rng.normal(0, nz.range_std_m)
            az = rae[i, 1] + rng.normal(0, nz.angle_std_rad)
            el = rae[i, 2] + rng.normal(0, nz.angle_std_rad)
            p = geo.rae_to_enu(r, az, el)
            cov = geo.covariance_enu(r, az, el, nz.range_std_m, nz.angle_std_rad, nz.angle_std_rad)
            u = (P[i] - geo.position_enu_m) / max(rae[i, 0], 1e-6)
            dets.append(RadarDetection(range_m=float(r), az_rad=float(np.mod(az, 2 * np.pi)), el_rad=float(el),
                                       range_std_m=nz.range_std_m, az_std_rad=nz.angle_std_rad,
                                       el_std_rad=nz.angle_std_rad, p_enu_m=np.asarray(p, float).tolist(),
                                       cov_enu_m2=np.asarray(cov, float).ravel().tolist(),
                                       radial_velocity_mps=float(V[i] @ u), snr_db=20.0,
                                       class_scores=_scores(rng, labels[i], nz)))
        return RadarDetections(site=self.site.site.name, rooftop=cfg.rooftop, radar_id=radar_id, stamp_ns=stamp_ns,
                               seq=seq, detections=dets)
