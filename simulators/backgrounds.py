"""Static camera backgrounds: sky gradient, clouds, sun glare, a building skyline, and opt-in scenery.

One background per camera, weather and variant seed (the renderer caches it): radiance relative
to the clear-sky zenith for every pixel, the emission of lit windows (seen at night), and the
airlight of each line of sight (what haze blends a target towards). Directions come from the
camera model's pixel centres (camera-model pixels, :mod:`common.camera_model`).

The skyline is a ring of distant buildings (300-3000 m) around the camera. With ``scenery`` the
part of the view below the horizon also shows what a rooftop camera looks down on
(:mod:`simulators.scenery`): ground, fields, roads, treelines, low buildings and roofs, in
front of the skyline; pixels at or above the horizon are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from common.camera_model import PinholeCamera
from simulators.scenery import render_scenery

__all__ = ["VISIBILITY_M", "WINDOW_EMISSION_E", "Background", "build_background", "pixel_dirs_enu"]

WINDOW_EMISSION_E = 40.0  # lit windows at night, electrons at the longest exposure
VISIBILITY_M = {"clear": 20000.0, "haze": 1500.0, "rain": 3000.0}  # meteorological range (2 % contrast)


def pixel_dirs_enu(camera: PinholeCamera) -> np.ndarray:
    """(H, W, 3) float32 unit ray directions in ENU for every pixel centre (no distortion)."""
    w, h = camera.image_size_px
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    Ki = np.linalg.inv(camera.K).astype(np.float32)
    x = Ki[0, 0] * u + Ki[0, 1] * v + Ki[0, 2]
    y = Ki[1, 1] * v + Ki[1, 2]
    R = camera.R_enu_from_cam.astype(np.float32)
    d = np.stack([R[0, 0] * x + R[0, 1] * y + R[0, 2], R[1, 0] * x + R[1, 1] * y + R[1, 2],
                  R[2, 0] * x + R[2, 1] * y + R[2, 2]], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d


@dataclass(frozen=True)
class Background:
    """Radiance (H, W, 3), window emission (H, W, 1) and airlight (H, W, 3) of one camera's view."""

    radiance: np.ndarray  # (H, W, 3) float32, relative to the clear-sky zenith
    emission_e: np.ndarray  # (H, W, 1) float32, lit windows at the longest exposure, electrons
    airlight: np.ndarray  # (H, W, 3) float32, sky radiance without buildings (the airlight of each line of sight)


def build_background(camera: PinholeCamera, weather: str, seed: int, scenery: bool = False) -> Background:
    """The static background of one camera: sky, clouds, sun glare, skyline (and scenery).

    Parameters
    ----------
    camera : the camera model (pixel rays from its K and attitude, no distortion).
    weather : "clear", "haze" or "rain" (sky colour, cloud cover, visibility).
    seed : background variant; the same seed gives the same sky and skyline with or without
        ``scenery``.
    scenery : add ground, fields, roads, treelines and low buildings with roofs below the
        horizon (:func:`simulators.scenery.render_scenery`); off, the background is what it always was.
    """
    rng = np.random.default_rng(seed)
    w, h = camera.image_size_px
    d = pixel_dirs_enu(camera)
    el = np.arcsin(np.clip(d[..., 2], -1, 1))
    az = np.arctan2(d[..., 0], d[..., 1])
    # sky: blue zenith to pale horizon (BGR); greyer in haze and rain
    zen = np.array([0.95, 0.62, 0.38], np.float32)
    hor = np.array([0.92, 0.88, 0.84], np.float32)
    grey = {"clear": 0.0, "haze": 0.7, "rain": 0.9}[weather]
    dim = {"clear": 1.0, "haze": 0.95, "rain": 0.7}[weather]
    zen = (1 - grey) * zen + grey * np.float32(0.85)
    hor = (1 - grey) * hor + grey * np.float32(0.88)
    s = np.clip(np.sin(np.maximum(el, 0.0)), 0, 1)[..., None] ** 0.6
    rad = (hor + (zen - hor) * s) * np.float32(dim)
    # clouds: two octaves of smooth noise in image space, thresholded by a drawn cover
    cover = float(rng.uniform(0.0, 0.7)) if weather == "clear" else float(rng.uniform(0.5, 1.0))
    n = np.zeros((h, w), np.float32)
    for cells, amp in ((6, 1.0), (18, 0.45)):
        small = rng.random((cells * h // w + 2, cells + 2)).astype(np.float32)
        n += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    n /= 1.45
    cloud = np.clip((n - (1.0 - cover)) * 4.0, 0, 1)[..., None]
    cloud_rad = np.float32(0.95 * dim) - np.float32(0.25) * cloud
    rad = rad * (1 - cloud * 0.9) + cloud_rad * cloud * 0.9
    # sun glare (not through rain)
    if weather != "rain":
        sun_az, sun_el = rng.uniform(-np.pi, np.pi), rng.uniform(np.radians(8), np.radians(55))
        sun = np.array([np.sin(sun_az) * np.cos(sun_el), np.cos(sun_az) * np.cos(sun_el), np.sin(sun_el)],
                       np.float32)
        ang = np.arccos(np.clip(d @ sun, -1, 1))
        glare = 1.6 * np.exp(-ang / 0.03) + 0.35 * np.exp(-ang / 0.25)
        rad = rad + (glare * (1.0 if weather == "clear" else 0.5))[..., None].astype(np.float32) * np.float32(
            [0.85, 0.95, 1.0])
    # skyline: buildings as azimuth intervals with a top elevation and a distance
    nb = 720
    top_el = np.full(nb, np.radians(-2.0), np.float32)
    shade = np.zeros(nb, np.float32)
    dist = np.full(nb, 2000.0, np.float32)
    i = 0
    while i < nb:
        width = int(rng.integers(4, 30))
        top_el[i:i + width] = np.radians(rng.uniform(-1.0, 1.0) + rng.exponential(2.5))
        shade[i:i + width] = rng.uniform(0.12, 0.45)
        dist[i:i + width] = rng.uniform(300, 3000)
        i += width
    ib = ((az + np.pi) / (2 * np.pi) * nb).astype(np.int32) % nb
    building = el < top_el[ib]
    t = np.exp(-3.912 * dist[ib] / VISIBILITY_M[weather])
    bshade = shade[ib] * dim
    # windows: a floor/column grid on each facade
    windows = (np.sin(el * 900.0) > 0.3) & (np.sin(az * 1400.0) > 0.2) & (el < top_el[ib] - 0.004)
    brad = (bshade * (1 + 0.25 * windows))[..., None] * np.float32([1.0, 0.97, 0.93])
    airlight = hor * np.float32(dim)
    brad = brad * t[..., None] + airlight * (1 - t[..., None])
    sky = rad.astype(np.float32)
    rad = np.where(building[..., None], brad, rad).astype(np.float32)
    lit = windows & building & (rng.random(nb)[ib] < 0.5)
    emission = (lit * WINDOW_EMISSION_E * t).astype(np.float32)[..., None]
    if scenery:  # below the horizon only: nearer than the skyline, hazed and lit like it
        sc = render_scenery(camera, d, seed, np.where(building, dist[ib], np.float32(np.inf)))
        t_sc = np.exp(-3.912 * sc.range_m / VISIBILITY_M[weather])[:, None]
        rad[sc.mask] = sc.reflectance * dim * t_sc + airlight * (1 - t_sc)
        emission[sc.mask, 0] = sc.lit * WINDOW_EMISSION_E * t_sc[:, 0]
    return Background(np.ascontiguousarray(rad), emission, np.ascontiguousarray(sky))
