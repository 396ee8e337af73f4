"""Thermal camera simulator: 8-bit white-hot frames of targets by their heat, and their labels.

:func:`render_frame` is the thermal twin of :func:`simulators.camera_render.render_frame`
(same arguments, same :class:`~simulators.camera_render.Label`, same (H, W, 3) uint8 BGR
output, grey in every channel as the real thermal videos decode): the static LWIR background
of :mod:`simulators.thermal_scene` (cold sky, warmer clouds, skyline, ground, opt-in
scenery; cached per camera, conditions, variant and scenery), every target's parts by their
heat (:mod:`simulators.thermal_targets`) projected with the SAME
:class:`~common.camera_model.PinholeCamera` the agents and fusion use, the atmosphere
between (``tau L + (1 - tau) L(T_air)``: hotter and nearer targets show more contrast, haze
and rain take it away with range), then the core of :mod:`simulators.thermal_sensor`
(optics blur, vignetting, fixed-pattern noise fixed per camera, temporal noise, AGC).
Images of any size; the usual cores are 320x256 and 640x512.

Units: radiance in W m^-2 sr^-1 (8-14 um band), temperatures in kelvin. Day and night
differ only by the scene's temperatures (:mod:`simulators.thermal_physics`), never by the
noise. A label's ``cnr`` is the mean radiance contrast over the target's solid pixels (after
the optics blur, as the detector sees it) divided by the temporal noise (``NETD_K``).
Pixel conventions as in the visible renderer: drawing in camera-model pixels, label boxes
edge-style, ``center_uv_px = camera.project(p_enu_m)``.
"""

from __future__ import annotations

from collections import OrderedDict

import cv2
import numpy as np

from common.camera_model import PinholeCamera
from simulators.camera_render import _AA_SHIFT, Label, _camera_key, _lru_get, _R_enu_from_body
from simulators.environment import Environment
from simulators.targets import TargetState
from simulators.thermal_physics import (
    ThermalConditions,
    band_radiance_w_m2sr,
    d_radiance_d_t,
    thermal_conditions,
)
from simulators.thermal_scene import scene_geometry, scene_radiance
from simulators.thermal_sensor import (
    HOUSING_RISE_K,
    NETD_K,
    PSF_SIGMA_PX,
    REF_K,
    AgcSettings,
    agc_8bit,
    camera_seed,
    noise_crop,
    sensor_pattern,
)
from simulators.thermal_targets import thermal_parts

__all__ = ["Label", "noise_radiance_w_m2sr", "render_frame", "render_radiance"]

_SUPERSAMPLE = 4
_BG_CACHE: OrderedDict = OrderedDict()
_GEOM_CACHE: OrderedDict = OrderedDict()
_TRANSFER_CACHE: OrderedDict = OrderedDict()


def noise_radiance_w_m2sr() -> float:
    """The temporal noise of the core as a radiance, W m^-2 sr^-1 rms (``NETD_K`` at 300 K)."""
    return NETD_K * d_radiance_d_t(REF_K)


def _background(camera: PinholeCamera, cond: ThermalConditions, seed: int, scenery: bool) -> np.ndarray:
    """Cached static background radiance after the optics' blur, (H, W) float32 (the view's
    geometry cached apart, so other light levels of one view cost only their radiance)."""
    key = (_camera_key(camera), cond.weather, seed, scenery)

    def build():
        geom = _lru_get(_GEOM_CACHE, key, lambda: scene_geometry(camera, cond.weather, seed, scenery))
        return cv2.GaussianBlur(scene_radiance(geom, cond), (0, 0), PSF_SIGMA_PX, borderType=cv2.BORDER_REFLECT)

    return _lru_get(_BG_CACHE, (*key, cond), build)


def _transfer(size_px: tuple[int, int], seed: int, cond: ThermalConditions) -> tuple[np.ndarray, np.ndarray]:
    """Radiance -> counts of one core, ``counts_k = L gain_k + offset_k`` before temporal noise (cached).

    Folds the vignetting with the housing's emission, the kelvin-equivalent scale at
    ``REF_K`` (counts from the shutter, at the housing's temperature: the core's flat field)
    and the fixed pattern (gain and offset) into two (H, W) float32 maps.
    """
    def build():
        pattern = sensor_pattern(size_px, seed)
        l_housing = float(band_radiance_w_m2sr(cond.air_k + HOUSING_RISE_K))  # also the shutter's
        per_k = 1.0 / d_radiance_d_t(REF_K)
        gain_k = pattern.vignette * pattern.gain * np.float32(per_k)
        offset_k = ((1 - pattern.vignette) * l_housing - l_housing) * pattern.gain * np.float32(per_k) + pattern.offset_k
        return gain_k.astype(np.float32), offset_k.astype(np.float32)

    return _lru_get(_TRANSFER_CACHE, (tuple(size_px), seed, cond), build)


def _env_radiance(cond: ThermalConditions) -> float:
    """What target surfaces reflect: half sky (at 30 deg), half ground at the air temperature."""
    return 0.5 * (float(cond.sky_radiance_w_m2sr(np.radians(30.0))) + float(band_radiance_w_m2sr(cond.air_k)))


def _coverage(uv_px: np.ndarray, hull: bool, shape_hw: tuple[int, int]) -> np.ndarray:
    """(h, w) float32 share of each pixel a polygon covers (ROI-local camera-model pixels).

    Filled without antialiasing on a ``_SUPERSAMPLE`` x finer grid and area-averaged, so a
    part's flux is its true area (an antialiased fill adds about half a pixel all round,
    which would make sub-pixel motors and engines far too bright at range); a part too small
    to cover one sub-pixel puts its area on the pixel under its centre.
    """
    ss, shift = _SUPERSAMPLE, _AA_SHIFT
    pts = np.round(((uv_px + 0.5) * ss - 0.5) * (1 << shift)).astype(np.int32)
    if hull:
        pts = cv2.convexHull(pts)
    pts = pts.reshape(-1, 1, 2)
    h, w = shape_hw
    fine = np.zeros((h * ss, w * ss), np.uint8)
    cv2.fillPoly(fine, [pts], 1, cv2.LINE_8, shift)
    cover = cv2.resize(fine.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    area_px = cv2.contourArea(pts.astype(np.float32)) / float((1 << shift) * ss) ** 2
    drawn_px = float(cover.sum())
    if drawn_px <= 0.0 and area_px > 0.0:
        c = np.clip(np.rint(uv_px.mean(axis=0)).astype(int), 0, (w - 1, h - 1))
        cover[c[1], c[0]] = min(1.0, area_px)
    elif drawn_px > 2.0 * area_px and drawn_px < 2.0:  # a sliver caught by one sub-pixel
        cover *= np.float32(area_px / drawn_px)
    return cover


def _draw_target(camera, state: TargetState, t_s: float, cond: ThermalConditions, rad: np.ndarray):
    """Composite one target into the radiance ``rad`` (in place); its Label or None if not visible."""
    w, h = camera.image_size_px
    R = _R_enu_from_body(state.yaw_rad)
    p0 = np.asarray(state.p_enu_m, float)
    parts = thermal_parts(state, t_s, cond, _env_radiance(cond))
    projected = []
    for pts_body, l_part, alpha, hull in parts:
        uv, front = camera.project(pts_body @ R.T + p0)
        if not np.all(front):
            return None
        projected.append((uv, l_part, alpha, hull))
    uv_all = np.vstack([q[0] for q in projected])
    lo_px = np.maximum(np.floor(uv_all.min(0)).astype(int) - 3, 0)  # 3 px for the optics' blur
    hi_px = np.minimum(np.ceil(uv_all.max(0)).astype(int) + 4, (w, h))
    if np.any(hi_px - lo_px < 1):
        return None  # off the image
    rx1, ry1 = (int(v) for v in lo_px)
    roi = (slice(ry1, int(hi_px[1])), slice(rx1, int(hi_px[0])))
    rng_m = float(np.linalg.norm(p0 - camera.position_enu_m))
    tau = float(cond.transmission(rng_m))
    l_path = (1.0 - tau) * float(band_radiance_w_m2sr(cond.air_k))
    bg = rad[roi].copy()
    comp = bg.copy()
    body = np.zeros(bg.shape, np.float32)  # coverage of the airframe (not the exhaust gas)
    solid = np.zeros(bg.shape, np.float32)
    for uv, l_part, alpha, hull in projected:
        cover = _coverage(uv - (rx1, ry1), hull, bg.shape)
        a = cover * np.float32(alpha)
        comp = comp * (1 - a) + np.float32(tau * l_part + l_path) * a
        gas = hull and alpha < 0.99
        if not gas:
            body = np.maximum(body, cover)
        if alpha >= 0.99:
            solid = np.maximum(solid, a)
    delta = cv2.GaussianBlur(comp - bg, (0, 0), PSF_SIGMA_PX, borderType=cv2.BORDER_CONSTANT)
    rad[roi] = bg + delta
    if body.max() <= 0:
        return None
    ys, xs = np.nonzero(body > 0.25 * min(1.0, float(body.max())))  # a sub-pixel target: its brightest pixels
    box = (float(xs.min() + rx1), float(ys.min() + ry1), float(xs.max() + rx1 + 1), float(ys.max() + ry1 + 1))
    lo, hi = uv_all.min(0) + 0.5, uv_all.max(0) + 0.5  # edge coordinates of the projected shape
    inside = np.clip(hi, 0, (w, h)) - np.clip(lo, 0, (w, h))
    if np.prod(inside + 1.0) < 0.3 * np.prod(hi - lo + 1.0):
        return None  # mostly outside the frame
    wgt = solid if solid.sum() > 0 else body
    cnr = float((np.abs(delta) * wgt).sum() / (wgt.sum() * noise_radiance_w_m2sr()))
    c_uv, _ = camera.project(p0[None])
    return Label(int(state.target_id), state.cls, box, (float(c_uv[0, 0]), float(c_uv[0, 1])), rng_m, cnr)


def render_radiance(camera: PinholeCamera, states: list[TargetState], env: Environment, t_s: float,
                    background: int | None = None, scenery: bool = False) -> tuple[np.ndarray, list[Label]]:
    """Noise-free band radiance at the lens after the optics' blur, (H, W) float32 W m^-2 sr^-1, and labels."""
    cond = thermal_conditions(env)
    rad = _background(camera, cond, 0 if background is None else int(background), bool(scenery)).copy()
    labels = []
    for st in states:
        lab = _draw_target(camera, st, t_s, cond, rad)
        if lab is not None:
            labels.append(lab)
    return rad, labels


def render_frame(camera: PinholeCamera, states: list[TargetState], env: Environment, t_s: float,
                 rng: np.random.Generator, background: int | None = None, scenery: bool = False,
                 sensor_seed: int | None = None,
                 agc: AgcSettings | None = None) -> tuple[np.ndarray, list[Label]]:
    """Render one thermal camera frame.

    Parameters
    ----------
    camera : the site's camera model (built with :func:`common.sensors.build_cameras`).
    states : targets at time ``t_s`` (site ENU frame).
    env : light and weather (light only sets the scene's temperatures).
    t_s : capture time, seconds (rotor phase, wing flap).
    rng : seeded generator; the frame is a pure function of its inputs and the rng state.
        The temporal noise is drawn before any target, so the same seed with and without a
        target gives the same noise.
    background : background variant seed (clouds, skyline, ground); None is variant 0.
    scenery : ground scenery below the horizon (:mod:`simulators.scenery`).
    sensor_seed : the core's fixed pattern; None derives it from the camera (pose and
        intrinsics), so one camera keeps one pattern in every frame and process.
    agc : the output AGC (:class:`simulators.thermal_sensor.AgcSettings`; None: its defaults).

    Returns
    -------
    bgr : (H, W, 3) uint8 frame, the same grey in each channel (white hot).
    labels : one :class:`Label` per target drawn in the frame, in the order of ``states``.
    """
    w, h = camera.image_size_px
    cond = thermal_conditions(env)
    noise = noise_crop(h, w, rng)
    rad, labels = render_radiance(camera, states, env, t_s, background, scenery)
    seed = camera_seed(repr(_camera_key(camera)).encode()) if sensor_seed is None else int(sensor_seed)
    gain_k, offset_k = _transfer((w, h), seed, cond)
    counts_k = rad * gain_k
    counts_k += offset_k
    counts_k += np.float32(NETD_K) * noise
    grey = agc_8bit(counts_k, agc or AgcSettings())
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), labels
