"""Camera simulator: physics-based BGR frames of the sky with targets, and their labels.

:func:`render_frame` draws what a rooftop camera sees: a sky gradient, clouds, sun glare and
a building skyline, optionally with ground scenery below the horizon (the static background of
:mod:`simulators.backgrounds`, cached per camera, weather, background seed and scenery), then
every target as a simple 3D shape (fuselage ellipsoid, tail boom or arms, rotor blades
swept over the exposure time, flapping bird wings) projected with the SAME
:class:`~common.camera_model.PinholeCamera` the agents and fusion use, so pixel positions are
geometrically exact and pixel size follows size / range.

Radiometry (linear sensor): scene radiance is relative to the clear-sky zenith. The sensor
collects ``E_PER_LUX`` photo-electrons per lux at the longest exposure (1/30 s); auto
exposure brings the sky to ``AE_TARGET_E`` electrons when there is light enough, and the
analogue gain maps the sky to ~200 DN up to ``GAIN_MAX_DN_PER_E``. Noise is shot noise plus
read noise, ``sigma_e = sqrt(signal_e + READ_NOISE_E**2)``, so at night (1 lux: ~2 sky
electrons) a target's contrast falls below the noise by physics, not by a flag. Haze and
rain lower contrast with range (Koschmieder transmission towards the horizon airlight).

Conventions: drawing is in camera-model pixels (pixel centres at integer (u, v), the OpenCV
convention), so a label's ``center_uv_px`` is exactly ``camera.project(p_enu_m)``; label boxes
``bbox_px`` are edge-style (pixel column i covers [i, i + 1]) like every detector and labelled
dataset, and :func:`common.camera_model.bbox_center_uv_px` maps their centre to the camera
model. Body frame of a target: x right, y forward, z up; heading ``yaw_rad`` clockwise from north.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from common.camera_model import PinholeCamera
from simulators.backgrounds import build_background
from simulators.environment import Environment
from simulators.targets import TargetState

__all__ = [
    "AE_TARGET_E",
    "E_PER_LUX",
    "GAIN_MAX_DN_PER_E",
    "READ_NOISE_E",
    "Label",
    "exposure",
    "render_frame",
]

E_PER_LUX = 2.0  # sky photo-electrons per lux at the longest exposure (1/30 s)
AE_TARGET_E = 5000.0  # auto-exposure target for the sky, electrons
READ_NOISE_E = 3.0  # read noise, electrons rms
GAIN_MAX_DN_PER_E = 2.56  # analogue gain limit, DN per electron
SKY_TARGET_DN = 200.0
MAX_EXPOSURE_S = 1.0 / 30.0
_AA_SHIFT = 4  # fillPoly sub-pixel bits (1/16 px)


@dataclass(frozen=True)
class Label:
    """Ground truth for one target drawn in a frame.

    Attributes
    ----------
    target_id, cls : identity and class name.
    bbox_px : (x1, y1, x2, y2) tight box of the drawn shape clipped to the image, edge-style
        pixels (a shape covering pixel columns i0..i1 has x1 = i0, x2 = i1 + 1).
    center_uv_px : (u, v) = ``camera.project(p_enu_m)`` of the true position, camera-model pixels.
    range_m : distance from the optical centre, metres.
    cnr : contrast-to-noise ratio of the drawn target (mean |target - background| over its
        solid pixels divided by the noise sigma there); below ~1 it is lost in noise.
    """

    target_id: int
    cls: str
    bbox_px: tuple[float, float, float, float]
    center_uv_px: tuple[float, float]
    range_m: float
    cnr: float

    @property
    def height_px(self) -> float:
        return self.bbox_px[3] - self.bbox_px[1]

    def as_dict(self) -> dict:
        return {"target_id": self.target_id, "cls": self.cls, "bbox_px": list(self.bbox_px),
                "center_uv_px": list(self.center_uv_px), "range_m": self.range_m, "cnr": self.cnr}


def exposure(env: Environment) -> tuple[float, float, float]:
    """Sensor operating point for a light level.

    Returns
    -------
    sky_e : electrons collected from the clear-sky zenith radiance.
    gain_dn_per_e : analogue gain, DN per electron.
    exposure_s : exposure time, seconds (sets rotor motion blur).
    """
    available_e = E_PER_LUX * env.light_lux
    sky_e = min(AE_TARGET_E, available_e)
    gain = min(SKY_TARGET_DN / sky_e, GAIN_MAX_DN_PER_E)
    return sky_e, gain, MAX_EXPOSURE_S * sky_e / available_e


# ----------------------------------------------------------------------------- background
def _camera_key(camera: PinholeCamera) -> tuple:
    return (camera.K.tobytes(), camera.R_enu_from_cam.tobytes(), camera.position_enu_m.tobytes(),
            camera.image_size_px)


_BG_CACHE: OrderedDict = OrderedDict()
_DN_CACHE: OrderedDict = OrderedDict()
_NOISE_BANK: dict = {}


def _lru_get(cache: OrderedDict, key, build, size: int = 6):
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    val = build()
    cache[key] = val
    while len(cache) > size:
        cache.popitem(last=False)
    return val


def _background_dn(camera: PinholeCamera, env: Environment, seed: int, scenery: bool = False):
    """Cached noise-free background in DN and its noise sigma, both (H, W, 3) float32."""
    bg = _lru_get(_BG_CACHE, (_camera_key(camera), env.weather, seed, scenery),
                  lambda: build_background(camera, env.weather, seed, scenery))

    def build():
        sky_e, gain, exp_s = exposure(env)
        e = bg.radiance * np.float32(sky_e) + bg.emission_e * np.float32(exp_s / MAX_EXPOSURE_S)
        dn = e * np.float32(gain)
        sigma = np.sqrt(e + np.float32(READ_NOISE_E ** 2)) * np.float32(gain)
        return dn.astype(np.float32), sigma.astype(np.float32)

    dn, sigma = _lru_get(_DN_CACHE, (_camera_key(camera), env, seed, scenery), build)
    return bg, dn, sigma


def _noise_bank(h: int, w: int) -> np.ndarray:
    """A fixed field of standard normal noise larger than the frame; frames take random crops."""
    if (h, w) not in _NOISE_BANK:
        _NOISE_BANK[(h, w)] = np.random.default_rng(0x5EED).standard_normal((h + 97, w + 131, 3),
                                                                           dtype=np.float32)
    return _NOISE_BANK[(h, w)]


# ----------------------------------------------------------------------------- targets
def _basis(axis) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


_SPHERE = None


def _ellipsoid(centre, semi) -> np.ndarray:
    """Surface points (M, 3) of an axis-aligned ellipsoid in the body frame."""
    global _SPHERE
    if _SPHERE is None:
        k = np.arange(120) + 0.5
        phi = np.arccos(1 - 2 * k / 120)
        th = np.pi * (1 + 5 ** 0.5) * k
        _SPHERE = np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])
    return np.asarray(centre) + _SPHERE * np.asarray(semi)


def _segment(a, b, radius: float) -> np.ndarray:
    """Points (M, 3) on a thin rod from a to b (its silhouette is their convex hull)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    e1, e2 = _basis(b - a)
    ring = np.array([np.cos(t) * e1 + np.sin(t) * e2 for t in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
    return np.vstack([a + radius * ring, b + radius * ring])


def _parts(state: TargetState, t_s: float, exposure_s: float):
    """Body-frame parts: list of (points (M, 3) m, kind, reflectance (3,), alpha, hull)."""
    p = state.params
    body_col = np.asarray(p.colour_bgr, float) / 255.0 * 0.9 + 0.03
    dark = np.array([0.08, 0.08, 0.09])
    parts = []
    if p.cls == "bird":
        L, span = p.body_length_m, p.wing_span_m
        parts.append((_ellipsoid((0, 0, 0), (0.08 * span, L / 2, 0.06 * span)), body_col, 1.0))
        parts.append((_ellipsoid((0, L / 2, 0.01 * span), (0.04 * span,) * 3), body_col, 1.0))
        flap = 0.7 * np.sin(2 * np.pi * p.flap_rate_hz * t_s + 0.37 * state.target_id)
        root, chord, half = 0.06 * span, 0.22 * span, span / 2 - 0.06 * span
        for side in (-1, 1):
            c, s = np.cos(flap), np.sin(flap)
            tip = np.array([side * (root + half * c), -0.05 * span, half * s])
            wing = np.array([[side * root, chord / 2, 0], [side * root, -chord / 2, 0],
                             tip + [0, -0.3 * chord, 0], tip + [0, 0.25 * chord, 0]])
            parts.append((wing, body_col * 0.85, 1.0))
        return parts
    if p.cls == "airplane":
        return _airplane_parts(p, body_col)
    if p.cls == "helicopter":
        L = p.rotors[0].blade_length_m
        parts.append((_ellipsoid((0, 0.1 * p.body_length_m, 0),
                                 (0.18 * p.body_length_m, p.body_length_m / 2, p.body_height_m / 2)), body_col, 1.0))
        tail = p.rotors[1].hub_body_m
        parts.append((_segment((0, -0.2 * p.body_length_m, 0), tail, 0.03 * L), body_col, 1.0))
        parts.append((_segment((0, 0, 0), p.rotors[0].hub_body_m, 0.02 * L), dark, 1.0))
    else:
        arm_end = [r.hub_body_m for r in p.rotors]
        parts.append((_ellipsoid((0, 0, 0), (p.body_length_m / 2, p.body_length_m / 2, p.body_height_m / 2)),
                      body_col, 1.0))
        for hub in arm_end:
            parts.append((_segment((0, 0, 0), hub, 0.1 * p.body_length_m), body_col * 0.8, 1.0))
    # blades swept over the exposure: a sector per blade, alpha = blade chord angle / sweep
    for r in p.rotors:
        e1, e2 = _basis(r.axis_body)
        sweep = min(2 * np.pi, 2 * np.pi * r.rate_hz * exposure_s)
        chord_rad = 0.18
        alpha = min(1.0, chord_rad / max(sweep, 1e-6)) if sweep > chord_rad else 1.0
        span_rad = max(sweep, chord_rad)
        for k in range(r.blades):
            a0 = r.phase_rad + 2 * np.pi * r.rate_hz * t_s + 2 * np.pi * k / r.blades
            a = np.linspace(a0, a0 + span_rad, max(4, int(span_rad / 0.15)))
            rim = np.asarray(r.hub_body_m) + r.blade_length_m * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
            parts.append((np.vstack([r.hub_body_m, rim]), dark, alpha, False))
            if sweep >= 2 * np.pi:
                break  # a full disc already
        if sweep >= 2 * np.pi:
            parts[-1] = (parts[-1][0], dark, min(1.0, r.blades * chord_rad / (2 * np.pi)), False)
    return parts


def _airplane_parts(p, body_col: np.ndarray) -> list:
    """A fixed-wing aircraft in the body frame (x right, y forward, z up): fuselage, swept
    wings, tailplane and fin; no moving parts (propellers are not drawn)."""
    L, span = p.body_length_m, p.wing_span_m
    fuselage = _ellipsoid((0, 0, 0), (0.055 * L, L / 2, p.body_height_m / 2))
    parts = [(fuselage, body_col, 1.0)]

    def panel(half_span_m, root_le, root_te, tip_le, tip_te, dihedral_m):  # one convex quad per side
        for side in (-1, 1):
            x, z = side * half_span_m, dihedral_m
            parts.append((np.array([[0, root_le, 0], [0, root_te, 0], [x, tip_te, z], [x, tip_le, z]]),
                          body_col * 0.9, 1.0))

    panel(span / 2, 0.12 * L, -0.06 * L, -0.08 * L, -0.14 * L, 0.02 * span)  # wings, swept back
    panel(0.18 * span, -0.36 * L, -0.48 * L, -0.44 * L, -0.5 * L, 0.0)  # tailplane
    parts.append((np.array([[0, -0.32 * L, 0], [0, -0.49 * L, 0], [0, -0.5 * L, 0.17 * L], [0, -0.43 * L, 0.17 * L]]),
                  body_col * 0.85, 1.0))  # fin
    return parts


def _R_enu_from_body(yaw_rad: float) -> np.ndarray:
    s, c = np.sin(yaw_rad), np.cos(yaw_rad)
    return np.column_stack([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _draw_target(camera, state, t_s, env, exposure_s, bg, dn, sigma, gain, sky_e, out, bank_crop):
    """Composite one target into ``out`` (in place); return its Label or None if not visible."""
    w, h = camera.image_size_px
    R = _R_enu_from_body(state.yaw_rad)
    p0 = np.asarray(state.p_enu_m, float)
    parts = _parts(state, t_s, exposure_s)
    polys, all_uv = [], []
    for part in parts:
        pts_body, col, alpha = part[0], part[1], part[2]
        uv, front = camera.project(pts_body @ R.T + p0)
        if not np.all(front):
            return None
        polys.append((uv, col, alpha, len(part) < 4))
        all_uv.append(uv)
    uv_all = np.vstack(all_uv)
    x1, y1 = np.floor(uv_all.min(0)).astype(int) - 2
    x2, y2 = np.ceil(uv_all.max(0)).astype(int) + 3
    rx1, ry1, rx2, ry2 = max(x1, 0), max(y1, 0), min(x2, w), min(y2, h)
    if rx2 - rx1 < 1 or ry2 - ry1 < 1:
        return None
    roi = (slice(ry1, ry2), slice(rx1, rx2))
    rng_m = float(np.linalg.norm(p0 - camera.position_enu_m))
    trans = float(env.transmission(rng_m))
    rad = bg.radiance[roi].copy()
    air = bg.airlight[roi]
    union = np.zeros(rad.shape[:2], np.float32)
    solid = np.zeros(rad.shape[:2], np.float32)
    scale = 1 << _AA_SHIFT
    for uv, col, alpha, hull in polys:
        pts = (uv - (rx1, ry1)) * scale
        pts = cv2.convexHull(np.round(pts).astype(np.int32)) if hull else np.round(pts).astype(np.int32)
        m = np.zeros(rad.shape[:2], np.uint8)
        cv2.fillPoly(m, [pts.reshape(-1, 1, 2)], 255, cv2.LINE_AA, _AA_SHIFT)
        a = m.astype(np.float32) * np.float32(alpha / 255.0)
        target_rad = np.asarray(col, np.float32) * np.float32(trans) + air * np.float32(1 - trans)
        rad = rad * (1 - a[..., None]) + target_rad * a[..., None]
        union = np.maximum(union, m.astype(np.float32) / 255.0)
        if alpha >= 0.99:
            solid = np.maximum(solid, a)
    e = rad * np.float32(sky_e) + bg.emission_e[roi] * np.float32(exposure_s / MAX_EXPOSURE_S) * (1 - union[..., None])
    t_dn = e * np.float32(gain)
    t_sig = np.sqrt(e + np.float32(READ_NOISE_E ** 2)) * np.float32(gain)
    out[roi] = t_dn + bank_crop[roi] * t_sig
    # label: tight box of the drawn shape, contrast-to-noise over its solid pixels
    ys, xs = np.nonzero(union > 0.25)
    if len(xs) == 0:
        return None
    box = (float(xs.min() + rx1), float(ys.min() + ry1), float(xs.max() + rx1 + 1), float(ys.max() + ry1 + 1))
    full_area = max((x2 - x1 - 5) * (y2 - y1 - 5), 1)
    if (box[2] - box[0]) * (box[3] - box[1]) < 0.3 * full_area:
        return None  # mostly outside the frame
    wgt = solid if solid.sum() > 0 else union
    delta = np.abs(np.clip(t_dn, 0, 255) - np.clip(dn[roi], 0, 255)).mean(axis=2)
    cnr = float((delta * wgt).sum() / (sigma[roi].mean(axis=2) * wgt).sum())
    c_uv, _ = camera.project(p0[None])
    return Label(int(state.target_id), state.cls, box, (float(c_uv[0, 0]), float(c_uv[0, 1])), rng_m, cnr)


# ----------------------------------------------------------------------------- frame
def render_frame(camera: PinholeCamera, states: list[TargetState], env: Environment, t_s: float,
                 rng: np.random.Generator, background: int | None = None,
                 scenery: bool = False) -> tuple[np.ndarray, list[Label]]:
    """Render one camera frame.

    Parameters
    ----------
    camera : the site's camera model (built with :func:`common.sensors.build_cameras`).
    states : targets at time ``t_s`` (site ENU frame).
    env : light and weather.
    t_s : capture time, seconds (rotor phase, wing flap).
    rng : seeded generator; the frame is a pure function of its inputs and the rng state.
        Noise and rain are drawn before any target, so the same seed with and without a
        target gives the same noise (useful to isolate a target).
    background : background variant seed (clouds, sun, skyline); None is variant 0.
    scenery : draw ground, fields, treelines and low buildings below the horizon
        (:mod:`simulators.scenery`); off by default, which keeps every frame as it was.

    Returns
    -------
    bgr : (H, W, 3) uint8 frame.
    labels : one :class:`Label` per target drawn in the frame (in front of the camera and
        mostly inside the image), in the order of ``states``.
    """
    w, h = camera.image_size_px
    bg, dn, sigma = _background_dn(camera, env, 0 if background is None else int(background), bool(scenery))
    sky_e, gain, exposure_s = exposure(env)
    bank = _noise_bank(h, w)
    oy, ox = int(rng.integers(0, bank.shape[0] - h + 1)), int(rng.integers(0, bank.shape[1] - w + 1))
    sign = np.float32(1.0 if rng.random() < 0.5 else -1.0)
    bank_crop = bank[oy:oy + h, ox:ox + w]
    out = np.multiply(bank_crop, sigma * sign if sign < 0 else sigma)
    out += dn
    if sign < 0:
        bank_crop = -bank_crop
    streaks = []
    if env.weather == "rain":
        n = int(rng.integers(40, 90))
        xy = rng.uniform((0, 0), (w, h), (n, 2))
        ln = rng.uniform(8, 30, n)
        streaks = [(xy[i], ln[i]) for i in range(n)]
    labels = []
    for st in states:
        lab = _draw_target(camera, st, t_s, env, exposure_s, bg, dn, sigma, gain, sky_e, out, bank_crop)
        if lab is not None:
            labels.append(lab)
    if streaks:
        level = float(min(255.0, 1.05 * sky_e * gain))  # drops lit like the sky, slightly brighter
        for (x, y), ln in streaks:
            cv2.line(out, (int(x), int(y)), (int(x + 0.25 * ln), int(y + ln)), (level, level, level), 1, cv2.LINE_AA)
    np.maximum(out, 0.0, out=out)
    return cv2.convertScaleAbs(out), labels
