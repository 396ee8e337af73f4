"""Synthetic tracking sequences with ground-truth identities, for evaluating the tracker.

Simple 3D trajectories are placed in front of a :class:`common.camera_model.PinholeCamera`
(the same forward model the simulators and fusion use), projected into its image, drawn
as small coloured shapes on a sky with sensor noise, and turned into detections by adding
centre/size noise, random misses, misses where a target is hidden (behind an occluding
pillar or a nearer target) and false alarms on empty sky. Frames come at the camera's rate
with jittered and occasionally dropped frames, so ``dt`` varies.

The tracker under test sees only the detections and the rendered pixels (for appearance);
the ground truth (``gt_ids``, ``gt_tlbr_px``, ``det_gt_ids``) is for scoring only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.interpolate import CubicSpline

from common.camera_model import PinholeCamera

__all__ = [
    "Sequence",
    "SequenceFrame",
    "SimTarget",
    "crossing_bounce",
    "crossing_pass",
    "make_sequence",
    "multi_target",
]


@dataclass(frozen=True)
class SimTarget:
    """A target flying a piecewise-linear path given in the camera's OpenCV frame.

    Attributes
    ----------
    target_id : ground-truth identity.
    times_s : (K,) increasing knot times, seconds.
    p_cam_m : (K, 3) positions at the knots, camera frame (x right, y down, z forward), metres.
    size_m : span, metres.
    colour_bgr : body colour.
    shape : "quadrotor", "helicopter" or "bird".
    smooth : fly a cubic spline through the knots (bounded acceleration, like a real airframe)
        instead of straight legs with instant turns.
    """

    target_id: int
    times_s: tuple[float, ...]
    p_cam_m: tuple[tuple[float, float, float], ...]
    size_m: float
    colour_bgr: tuple[int, int, int]
    shape: str = "quadrotor"
    smooth: bool = False

    def position_cam_m(self, t_s: float) -> np.ndarray:
        p = np.asarray(self.p_cam_m, float)
        if self.smooth:
            t = float(np.clip(t_s, self.times_s[0], self.times_s[-1]))
            return CubicSpline(self.times_s, p, axis=0, bc_type="clamped")(t)
        return np.array([np.interp(t_s, self.times_s, p[:, k]) for k in range(3)])


@dataclass
class SequenceFrame:
    stamp_s: float
    bgr: np.ndarray
    gt_ids: np.ndarray          # (K,) identities of visible targets
    gt_tlbr_px: np.ndarray      # (K, 4)
    det_tlbr_px: np.ndarray     # (N, 4)
    det_scores: np.ndarray      # (N,)
    det_class_probs: np.ndarray  # (N, 3)
    det_gt_ids: np.ndarray      # (N,) identity or -1 for a false alarm (scoring only)


@dataclass
class Sequence:
    name: str
    image_size_px: tuple[int, int]
    frames: list[SequenceFrame] = field(default_factory=list)


_CLASS_INDEX = {"helicopter": 0, "quadrotor": 1, "bird": 2}


def _draw(img: np.ndarray, shape: str, uv: np.ndarray, half_px: float, colour) -> None:
    u, v = float(uv[0]), float(uv[1])
    r = max(half_px, 1.5)
    c = tuple(int(x) for x in colour)
    ctr = (round(u), round(v))
    if shape == "quadrotor":
        t = max(1, int(r / 5))
        for sx, sy in ((1, 1), (1, -1)):
            p0 = (int(u - sx * r), int(v - sy * r * 0.5))
            p1 = (int(u + sx * r), int(v + sy * r * 0.5))
            cv2.line(img, p0, p1, c, t, cv2.LINE_AA)
        cv2.circle(img, ctr, max(1, int(r / 3)), c, -1, cv2.LINE_AA)
    elif shape == "helicopter":
        cv2.ellipse(img, ctr, (max(1, int(r * 0.6)), max(1, int(r * 0.3))), 0, 0, 360, c, -1, cv2.LINE_AA)
        cv2.line(img, (int(u - r), int(v - r * 0.4)), (int(u + r), int(v - r * 0.4)), c, max(1, int(r / 8)))
        cv2.line(img, ctr, (int(u + r), int(v)), c, max(1, int(r / 8)))
    else:
        pts = np.array([[u - r, v - r * 0.4], [u, v], [u + r, v - r * 0.4]], np.int32)
        cv2.polylines(img, [pts], False, c, max(1, int(r / 4)), cv2.LINE_AA)


def _box_cover(box, others) -> float:
    """Fraction of ``box`` (x1, y1, x2, y2) covered by the union-approximated ``others``."""
    area = max((box[2] - box[0]) * (box[3] - box[1]), 1e-9)
    covered = 0.0
    for o in others:
        w = min(box[2], o[2]) - max(box[0], o[0])
        h = min(box[3], o[3]) - max(box[1], o[1])
        if w > 0 and h > 0:
            covered += w * h
    return min(covered / area, 1.0)


def make_sequence(name: str, camera: PinholeCamera, targets: list[SimTarget], duration_s: float, fps: float,
                  rng: np.random.Generator, *, occluders_px=(), noise_px: float = 1.0, p_miss: float = 0.05,
                  fa_per_frame: float = 0.0, p_drop: float = 0.05, dt_jitter: float = 0.2,
                  sensor_noise: float = 4.0) -> Sequence:
    """Render a sequence and synthesise its detections.

    Parameters
    ----------
    occluders_px : iterable of (x1, y1, x2, y2) opaque image regions (pillars, buildings).
    noise_px : 1-sigma detection centre noise, pixels (box size noise is 5 % 1-sigma).
    p_miss : probability that a visible target is not detected.
    fa_per_frame : mean number of false alarms per frame (Poisson).
    p_drop : probability that a frame is dropped (the next one arrives 2 periods later).
    """
    w, h = camera.image_size_px
    seq = Sequence(name, (w, h))
    sky = np.empty((h, w, 3), np.uint8)
    rows = np.linspace(0.0, 1.0, h)[:, None]
    sky[:] = np.stack([200 + 40 * rows, 170 + 40 * rows, 130 + 50 * rows], axis=-1).astype(np.uint8)
    occ = [tuple(float(x) for x in o) for o in occluders_px]
    f_px = camera.focal_px
    t = 0.0
    noises = []
    for _ in range(4):  # a few sensor-noise fields, picked at random per frame (rendering cost)
        n = np.empty((h, w, 3), np.int16)
        cv2.setRNGSeed(int(rng.integers(1 << 30)))
        cv2.randn(n, 0, sensor_noise)
        noises.append(n)
    while t <= duration_s:
        img = sky.copy()
        noise = noises[int(rng.integers(len(noises)))]
        drawn = []
        for tg in targets:
            p_cam = tg.position_cam_m(t)
            if p_cam[2] < 1.0:
                continue
            p_enu = camera.position_enu_m + camera.R_enu_from_cam @ p_cam
            uv, front = camera.project(p_enu[None, :])
            if not front[0]:
                continue
            half = 0.5 * f_px * tg.size_m / p_cam[2]
            box = np.array([uv[0, 0] - half, uv[0, 1] - 0.6 * half, uv[0, 0] + half, uv[0, 1] + 0.6 * half])
            if box[2] < 0 or box[0] >= w or box[3] < 0 or box[1] >= h:
                continue
            drawn.append((p_cam[2], tg, uv[0], half, box))
        drawn.sort(key=lambda d: -d[0])  # far first: nearer targets paint over farther ones
        for _, tg, uv, half, _ in drawn:
            _draw(img, tg.shape, uv, half, tg.colour_bgr)
        for o in occ:
            cv2.rectangle(img, (int(o[0]), int(o[1])), (int(o[2]), int(o[3])), (70, 75, 80), -1)
        img = cv2.add(img.astype(np.int16), noise, dtype=cv2.CV_8U)
        gt_ids, gt_boxes, dets, det_ids, scores, probs = [], [], [], [], [], []
        for k, (z, tg, uv, half, box) in enumerate(drawn):
            nearer = [d[4] for d in drawn[k + 1:]]
            visible = 1.0 - _box_cover(box, occ + nearer)
            if visible < 0.5 or not (0 <= uv[0] < w and 0 <= uv[1] < h):
                continue
            clipped = np.clip(box, [0, 0, 0, 0], [w, h, w, h])
            gt_ids.append(tg.target_id)
            gt_boxes.append(clipped)
            if rng.random() < p_miss:
                continue
            c = 0.5 * (box[:2] + box[2:]) + rng.normal(0.0, noise_px, 2)
            size = (box[2:] - box[:2]) * (1.0 + rng.normal(0.0, 0.05, 2))
            d = np.clip(np.r_[c - size / 2, c + size / 2], [0, 0, 0, 0], [w, h, w, h])
            p = np.full(3, 0.1) + rng.uniform(0, 0.1, 3)
            p[_CLASS_INDEX[tg.shape]] = rng.uniform(0.6, 0.95)
            dets.append(d)
            det_ids.append(tg.target_id)
            scores.append(rng.uniform(0.5, 0.95))
            probs.append(p / p.sum())
        for _ in range(rng.poisson(fa_per_frame)):
            s = rng.uniform(6, 20)
            x, y = rng.uniform(0, w - s), rng.uniform(0, h - s)
            dets.append(np.array([x, y, x + s, y + 0.7 * s]))
            det_ids.append(-1)
            scores.append(rng.uniform(0.3, 0.6))
            probs.append(np.full(3, 1.0 / 3))
        seq.frames.append(SequenceFrame(
            t, img, np.asarray(gt_ids, int), np.asarray(gt_boxes, float).reshape(-1, 4),
            np.asarray(dets, float).reshape(-1, 4), np.asarray(scores, float), np.asarray(probs, float).reshape(-1, 3),
            np.asarray(det_ids, int)))
        step = (1.0 / fps) * (1.0 + rng.uniform(-dt_jitter, dt_jitter))
        if rng.random() < p_drop:
            step += 1.0 / fps
        t += step
    return seq


def crossing_bounce(camera: PinholeCamera, rng: np.random.Generator, fps: float = 10.0) -> Sequence:
    """Two targets fly at each other, meet behind a pillar, turn back there and re-emerge on
    the side each came from. A constant-velocity filter expects them to carry on through, so
    motion alone swaps the identities; appearance (different colour and shape) must not."""
    z = 45.0
    w, h = camera.image_size_px
    x_pillar = (w / 2 - camera.K[0, 2]) * z / camera.K[0, 0]
    a = SimTarget(1, (0.0, 3.0, 4.0, 7.0), ((-12, -2, z), (x_pillar - 0.4, -2, z), (x_pillar - 0.4, -2, z),
                                            (-12, -2.6, z)), 0.8, (40, 40, 200), "quadrotor")
    b = SimTarget(2, (0.0, 3.0, 4.0, 7.0), ((12, -2, z), (x_pillar + 0.4, -2, z), (x_pillar + 0.4, -2, z),
                                           (12, -1.4, z)), 1.1, (160, 60, 20), "helicopter")
    u0 = w / 2
    pillar = (u0 - 45, 0, u0 + 45, h)
    return make_sequence("crossing_bounce", camera, [a, b], 7.0, fps, rng, occluders_px=[pillar], p_miss=0.03)


def crossing_pass(camera: PinholeCamera, rng: np.random.Generator, fps: float = 10.0) -> Sequence:
    """Two targets at different ranges cross in open sky; the nearer hides the farther for a
    few frames and both carry straight on (motion alone suffices; appearance must not hurt)."""
    a = SimTarget(1, (0.0, 8.0), ((-14, -3, 50), (14, -3.5, 50)), 0.9, (30, 30, 30), "quadrotor")
    b = SimTarget(2, (0.0, 8.0), ((9, -2.2, 35), (-9, -2.6, 35)), 1.2, (40, 120, 200), "helicopter")
    return make_sequence("crossing_pass", camera, [a, b], 8.0, fps, rng, p_miss=0.03)


def multi_target(camera: PinholeCamera, rng: np.random.Generator, n_targets: int = 6, duration_s: float = 20.0,
                 fps: float = 10.0) -> Sequence:
    """Several targets on random smooth manoeuvring paths (2-8 m/s legs of 1.5-4 s), 8 % misses,
    0.3 false alarms per frame, dropped frames; colours drawn at random (some alike)."""
    targets = []
    shapes = ("quadrotor", "helicopter", "bird")
    for i in range(n_targets):
        times = [0.0]
        p = [np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.25, 0.05), 1.0]) * rng.uniform(30, 70)]
        while times[-1] < duration_s:  # legs of 1.5-4 s at 2-8 m/s, heading drawn per leg
            leg_s = rng.uniform(1.5, 4.0)
            direction = rng.normal(size=3) * np.array([1.0, 0.4, 0.6])
            step = direction / np.linalg.norm(direction) * rng.uniform(2.0, 8.0) * leg_s
            q = p[-1] + step
            q[2] = np.clip(q[2], 25.0, 80.0)
            q[0] = np.clip(q[0], -0.5 * q[2], 0.5 * q[2])
            q[1] = np.clip(q[1], -0.28 * q[2], 0.1 * q[2])
            times.append(times[-1] + leg_s)
            p.append(q)
        x, y, z = np.asarray(p).T
        shape = shapes[i % 3]
        size = {"quadrotor": 0.7, "helicopter": 1.3, "bird": 0.8}[shape] * rng.uniform(0.8, 1.2)
        colour = tuple(int(c) for c in rng.integers(10, 220, 3))
        targets.append(SimTarget(i + 1, tuple(times), tuple(map(tuple, np.c_[x, y, z])), size, colour, shape, True))
    return make_sequence("multi_target", camera, targets, duration_s, fps, rng, p_miss=0.08, fa_per_frame=0.3)
