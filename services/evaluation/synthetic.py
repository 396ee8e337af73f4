"""Detection-level synthetic sensors for engine tests and benchmarks (not the simulators).

Given true target positions, produce the messages a camera agent and a radar agent
would publish, through the SHARED sensor models (:func:`common.sensors.build_cameras`,
:func:`common.sensors.build_radars`): ``PinholeCamera.project`` plus pixel noise, and
``RadarGeometry.enu_to_rae`` plus noise, then ``rae_to_enu`` and ``covariance_enu``. The
fusion engine never sees the truth, only these messages. A seeded
``numpy.random.Generator`` is passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.camera_model import EDGE_TO_UV_PX
from common.config import SiteConfig
from common.messages import (
    V1_CLASSES,
    CameraDetection,
    CameraDetections,
    RadarDetection,
    RadarDetections,
)
from services.fusion.observations import SensorSuite

__all__ = ["DetectionSynth", "SyntheticTarget", "class_scores_for"]


@dataclass
class SyntheticTarget:
    """A target moving at constant velocity: p(t) = p0 + v (t - t0)."""

    target_id: int
    cls: str
    p0_enu_m: np.ndarray
    v_enu_mps: np.ndarray
    t0_ns: int = 0
    size_m: float = 0.6

    def p_at(self, t_ns: int) -> np.ndarray:
        return np.asarray(self.p0_enu_m, float) + np.asarray(self.v_enu_mps, float) * (t_ns - self.t0_ns) * 1e-9


def class_scores_for(cls: str | None, true_score: float, classes: tuple[str, ...] = V1_CLASSES) -> dict[str, float]:
    """Scores over the sensor's ``classes`` (by default the three a radar or a 3-class camera
    scores: no airplane key) giving ``true_score`` to ``cls`` and splitting the rest evenly;
    uniform when ``cls`` is not among them (the sensor cannot tell it); {} for None (no class)."""
    if cls is None:
        return {}
    if cls not in classes:
        return {c: 1.0 / len(classes) for c in classes}
    rest = (1.0 - true_score) / (len(classes) - 1)
    return {c: (true_score if c == cls else rest) for c in classes}


class DetectionSynth:
    """Camera and radar detection messages for known targets.

    Parameters
    ----------
    site : the site config (sensor models are built from it).
    rng : seeded generator for every noise draw.
    camera_score, radar_score : class score each kind gives the true class (None: no class).
    range_std_m, angle_std_rad : radar measurement noise (1-sigma).
    camera_classes : the classes the cameras score (``common.messages.CLASSES`` for a 4-class
        detector); the radar always scores the three it knows (no airplane).
    """

    def __init__(self, site: SiteConfig, rng: np.random.Generator, camera_score: float | None = 0.9,
                 radar_score: float | None = 0.85, range_std_m: float = 0.5, angle_std_rad: float = 0.01,
                 camera_classes: tuple[str, ...] = V1_CLASSES):
        self.site = site
        self.suite = SensorSuite(site)
        self.rng = rng
        self.camera_score = camera_score
        self.radar_score = radar_score
        self.range_std_m = range_std_m
        self.angle_std_rad = angle_std_rad
        self.camera_classes = tuple(camera_classes)
        self.seq: dict[str, int] = {}

    def _next(self, sensor_id: str) -> int:
        self.seq[sensor_id] = self.seq.get(sensor_id, -1) + 1
        return self.seq[sensor_id]

    def camera(self, camera_id: str, t_ns: int, targets: list[SyntheticTarget]) -> CameraDetections:
        cam = self.suite.cameras[camera_id]
        cfg = self.suite.camera_cfg[camera_id]
        w, h = cam.image_size_px
        dets = []
        for tg in targets:
            p = tg.p_at(t_ns)
            if not cam.in_view(p[None], margin_px=4.0)[0]:
                continue
            uv, _ = cam.project(p[None])
            uv = uv[0] + self.rng.normal(0.0, cfg.pixel_noise_px, 2)
            uv = np.clip(uv, 0.0, [w, h])
            rng_m = float(np.linalg.norm(p - cam.position_enu_m))
            half = max(1.0, 0.5 * cam.focal_px * tg.size_m / rng_m)
            e = uv - EDGE_TO_UV_PX  # boxes are edge-style, uv camera-model pixels (common.camera_model)
            box = [max(e[0] - half, 0.0), max(e[1] - half, 0.0), min(e[0] + half, w), min(e[1] + half, h)]
            score = self.camera_score
            dets.append(CameraDetection(bbox_px=[float(x) for x in box], center_uv_px=[float(uv[0]), float(uv[1])],
                                        class_scores=class_scores_for(tg.cls if score else None, score or 0.0,
                                                                      self.camera_classes),
                                        score=float(score or 0.5), track_id=tg.target_id))
        return CameraDetections(site=self.site.site.name, rooftop=cfg.rooftop, camera_id=camera_id, stamp_ns=t_ns,
                                seq=self._next(camera_id), image_size_px=[w, h], detections=dets)

    def truth_line(self, sensor_id: str, t_ns: int, targets: list[SyntheticTarget]) -> dict:
        """The truth at one sensor tick, in the simulator's truth-file format."""
        kind = self.suite.kind_of[sensor_id]
        recs = []
        for tg in targets:
            p = tg.p_at(t_ns)
            uv = None
            if kind == "camera":
                uv_px, front = self.suite.cameras[sensor_id].project(p[None])
                uv = [float(x) for x in uv_px[0]] if front[0] else None
            recs.append({"target_id": tg.target_id, "cls": tg.cls, "p_enu_m": [float(x) for x in p],
                         "v_enu_mps": [float(x) for x in tg.v_enu_mps],
                         "in_fov": {s: self.suite.sees(s, p) for s in self.suite.sensor_ids}, "uv_px": uv})
        return {"stamp_ns": int(t_ns), "sensor": sensor_id, "kind": kind, "rooftop": self.suite.rooftop_of[sensor_id],
                "site": self.site.site.name, "targets": recs}

    def radar(self, radar_id: str, t_ns: int, targets: list[SyntheticTarget]) -> RadarDetections:
        geo = self.suite.radars[radar_id]
        cfg = self.suite.radar_cfg[radar_id]
        dets = []
        for tg in targets:
            p = tg.p_at(t_ns)
            if not self.suite.sees(radar_id, p):
                continue
            r, az, el = geo.enu_to_rae(p[None])[0]
            r += self.rng.normal(0.0, self.range_std_m)
            az += self.rng.normal(0.0, self.angle_std_rad)
            el = float(np.clip(el + self.rng.normal(0.0, self.angle_std_rad), -1.57, 1.57))
            az = float(np.mod(az, 2 * np.pi))
            p_m = geo.rae_to_enu(r, az, el)
            cov = geo.covariance_enu(r, az, el, self.range_std_m, self.angle_std_rad, self.angle_std_rad)
            vr = float(geo.radial_velocity_mps(p[None], np.asarray(tg.v_enu_mps)[None])[0])
            score = self.radar_score
            dets.append(RadarDetection(
                range_m=float(r), az_rad=az, el_rad=el, range_std_m=self.range_std_m,
                az_std_rad=self.angle_std_rad, el_std_rad=self.angle_std_rad,
                p_enu_m=[float(x) for x in p_m], cov_enu_m2=[float(x) for x in cov.ravel()],
                radial_velocity_mps=vr, snr_db=20.0,
                class_scores=class_scores_for(tg.cls if score else None, score or 0.0)))
        return RadarDetections(site=self.site.site.name, rooftop=cfg.rooftop, radar_id=radar_id, stamp_ns=t_ns,
                               seq=self._next(radar_id), detections=dets)


def run_synthetic(engine, synth: DetectionSynth, targets: list[SyntheticTarget], t0_ns: int, duration_s: float,
                  camera_ids=None, radar_ids=None, camera_fps: float = 5.0, radar_hz: float = 4.0,
                  latency_s: float = 0.02, tick_s: float = 0.05, visible=None, tail_s: float = 0.0) -> dict:
    """Feed an engine from ``synth`` for ``duration_s`` and collect what it outputs.

    ``visible(sensor_id, t_ns) -> list[SyntheticTarget]`` may hide targets from a sensor
    (default: every target is offered; the sensor model decides what is in view). Each
    message arrives ``latency_s`` after capture; the engine steps every ``tick_s``, and goes on
    stepping ``tail_s`` past the last capture (to see tracks dropped).

    Returns {"alerts": [Alert], "tracks": [TrackList], "step_s": [seconds per step],
    "messages": [detection messages], "truth": [truth lines in the simulator's format]}.
    """
    import time

    cams = list(synth.suite.cameras) if camera_ids is None else list(camera_ids)
    rads = list(synth.suite.radars) if radar_ids is None else list(radar_ids)
    pick = visible or (lambda _s, _t: targets)
    cam_dt, rad_dt, tick = int(1e9 / camera_fps), int(1e9 / radar_hz), int(tick_s * 1e9)
    lat = int(latency_s * 1e9)
    next_cam, next_rad = t0_ns, t0_ns
    out = {"alerts": [], "tracks": [], "step_s": [], "messages": [], "truth": []}
    end = t0_ns + int(duration_s * 1e9)
    now = t0_ns
    pending: list[tuple[int, object]] = []
    while now <= end + int(max(engine.settings.late_allowance_s, tail_s) * 1e9) + tick:
        while next_cam <= now and next_cam <= end:
            for c in cams:
                pending.append((next_cam + lat, synth.camera(c, next_cam, pick(c, next_cam))))
                out["truth"].append(synth.truth_line(c, next_cam, targets))
            next_cam += cam_dt
        while next_rad <= now and next_rad <= end:
            for r in rads:
                pending.append((next_rad + lat, synth.radar(r, next_rad, pick(r, next_rad))))
                out["truth"].append(synth.truth_line(r, next_rad, targets))
            next_rad += rad_dt
        due = [m for m in pending if m[0] <= now]
        pending = [m for m in pending if m[0] > now]
        for arrival, msg in due:
            out["messages"].append(msg)
            (engine.admit_camera if msg.kind == "camera_detections" else engine.admit_radar)(msg, arrival)
        a = time.perf_counter()
        res = engine.step(now)
        out["step_s"].append(time.perf_counter() - a)
        out["alerts"] += res.alerts
        if res.tracks is not None:
            out["tracks"].append(res.tracks)
        now += tick
    return out
