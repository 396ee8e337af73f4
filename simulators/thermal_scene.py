"""Static thermal backgrounds: a cold sky with warmer clouds, a skyline, the ground and opt-in scenery.

:func:`build_thermal_background` gives, for every pixel of one camera, the LWIR band
radiance (W m^-2 sr^-1, :mod:`simulators.thermal_physics`) arriving at the lens from the
static scene, atmosphere included, before the optics' blur and the sensor. Directions come
from the camera model's pixel centres (:func:`simulators.backgrounds.pixel_dirs_enu`, ENU).

* Sky (elevation ``el`` > 0): the clear-sky emissivity law, ``eps(el) L(T_sky)``
  (:meth:`ThermalConditions.sky_radiance_w_m2sr`): coldest at the zenith, warmest at the horizon; clouds are a layer ``CLOUD_HEIGHT_M`` up
  (so they thin out in perspective towards the horizon) at the lapse-rate temperature of
  their height, adding ``c (1 - eps(el)) L(T_cloud)`` where their cover ``c`` is drawn.
* Below the horizon: the ground plane z = 0 (ground temperature mottled by fractal noise in
  metres), hazed by its range; a skyline ring of buildings (300-3000 m, window grid of glass
  that reflects the sky, heated walls a little warmer than the air) in front of it.
* ``scenery=True``: what :func:`simulators.scenery.render_scenery` casts below the horizon
  (fields, roads, treelines, buildings, poles) with temperatures from each surface's
  reflectance (its solar absorptance, vegetation by its green) and range.

The smooth parts (sky, clouds, the ground's mottling) are computed every ``_SMOOTH_STEP``
pixels and upsampled; edges (skyline, horizon, scenery) at full resolution. Deterministic:
the thermal background has its own random stream from the variant seed.
"""

from __future__ import annotations

import cv2
import numpy as np

from common.camera_model import PinholeCamera
from simulators.backgrounds import pixel_dirs_enu
from simulators.scenery import _Noise, render_scenery
from simulators.thermal_physics import (
    CLOUD_COVER,
    CLOUD_HEIGHT_M,
    ThermalConditions,
    band_radiance_w_m2sr,
)

__all__ = ["build_thermal_background", "direction_elevation_rad"]

_STREAM = 0x7E4A1  # second word of the thermal background's seed
_BINS = 720  # skyline azimuth bins (0.5 deg)
_SMOOTH_STEP = 4  # sky, clouds and ground mottle are computed on a grid this many pixels apart
GLASS_EMISSIVITY = 0.85
SURFACE_EMISSIVITY = 0.93


def direction_elevation_rad(dirs_enu: np.ndarray) -> np.ndarray:
    """Elevation of unit ENU directions (..., 3) above the horizontal, radians."""
    return np.arcsin(np.clip(dirs_enu[..., 2], -1.0, 1.0))


def _sky(cond: ThermalConditions, d, el, noise: _Noise, cover: float, fp_rad: float) -> np.ndarray:
    eps = cond.sky_emissivity(el)
    sky = cond.sky_radiance_w_m2sr(el)
    up = np.nonzero(el > np.radians(0.3))
    if cover > 0 and len(up[0]):
        h_m = CLOUD_HEIGHT_M[cond.weather]
        dz = d[..., 2][up]
        reach_m = h_m / dz  # slant range to the cloud layer
        x_m, y_m = d[..., 0][up] * reach_m, d[..., 1][up] * reach_m
        cells_m = 900.0
        n = noise.fbm(x_m / cells_m, y_m / cells_m, reach_m * fp_rad / dz / cells_m, 5) + 0.5
        c = np.clip((n - (1.0 - cover)) * 3.0, 0.0, 1.0)
        l_cloud = float(band_radiance_w_m2sr(cond.air_k_at(h_m)))
        sky[up] += c * (1.0 - eps[up]) * l_cloud
    return sky


def _seen(cond: ThermalConditions, t_k, range_m, l_reflected) -> np.ndarray:
    """Radiance of opaque surfaces at ``t_k`` seen over ``range_m`` (emission, reflection, path)."""
    tau = cond.transmission(range_m)
    l_surf = SURFACE_EMISSIVITY * band_radiance_w_m2sr(t_k) + (1 - SURFACE_EMISSIVITY) * l_reflected
    return tau * l_surf + (1 - tau) * band_radiance_w_m2sr(cond.air_k)


def _skyline(rng, el, az):
    """Buildings as azimuth intervals: (pixels (rows, cols) it covers, their distance m, wall offset K, windows)."""
    widths = rng.integers(4, 30, _BINS)
    starts = np.concatenate([[0], np.cumsum(widths)])
    n_seg = int(np.searchsorted(starts, _BINS)) + 1
    seg_of_bin = np.searchsorted(starts[1:n_seg + 1], np.arange(_BINS), side="right")
    top_rad = np.radians(rng.uniform(-1.0, 1.0, n_seg) + rng.exponential(2.5, n_seg))[seg_of_bin].astype(np.float32)
    dist_m = rng.uniform(300.0, 3000.0, n_seg)[seg_of_bin].astype(np.float32)
    wall_k = rng.uniform(-2.0, 2.0, n_seg)[seg_of_bin].astype(np.float32)
    cand = np.nonzero(el < top_rad.max())  # the sky above the tallest building is not looked at
    e, a = el[cand], az[cand]
    ib = ((a + np.pi) / (2 * np.pi) * _BINS).astype(np.int32) % _BINS
    top, dist = top_rad[ib], dist_m[ib]
    hit = np.nonzero(e < top)[0]
    e, a, top, dist, ib = e[hit], a[hit], top[hit], dist[hit], ib[hit]
    floors = np.mod(e * dist / 3.0, 1.0)  # 3 m floors, metres up the facade over its distance
    cols = np.mod(a * dist / 2.6, 1.0)  # 2.6 m window pitch
    windows = (floors > 0.3) & (floors < 0.75) & (cols < 0.5) & (e < top - 1.5 / dist)
    return (cand[0][hit], cand[1][hit]), dist, wall_k[ib], windows


def build_thermal_background(camera: PinholeCamera, cond: ThermalConditions, seed: int,
                             scenery: bool = False) -> np.ndarray:
    """(H, W) float32 band radiance reaching the lens from the static scene, W m^-2 sr^-1.

    Parameters
    ----------
    camera : the camera model (pixel rays from its K and attitude, no distortion; its height
        ``position_enu_m[2]`` above the ground, at least 2 m, sets the ground's range).
    cond : the scene's thermal conditions (:func:`simulators.thermal_physics.thermal_conditions`).
    seed : background variant (cloud layout, skyline, ground texture; scenery's own layout).
    scenery : cast the ground scenery of :mod:`simulators.scenery` below the horizon.
    """
    rng = np.random.default_rng([int(seed), _STREAM])
    noise = _Noise(rng)
    d = pixel_dirs_enu(camera)
    el = direction_elevation_rad(d)
    az = np.arctan2(d[..., 0], d[..., 1])
    h, w = el.shape
    fp_rad = 1.0 / camera.focal_px
    cover = float(rng.uniform(*CLOUD_COVER[cond.weather]))
    # smooth fields (sky, clouds, ground mottle) on a grid _SMOOTH_STEP times coarser, then upsampled
    lo_wh = (max(1, w // _SMOOTH_STEP), max(1, h // _SMOOTH_STEP))
    d_lo = cv2.resize(d, lo_wh, interpolation=cv2.INTER_AREA)
    d_lo /= np.linalg.norm(d_lo, axis=-1, keepdims=True)
    el_lo = direction_elevation_rad(d_lo)
    fp_lo = fp_rad * w / lo_wh[0]
    rad = cv2.resize(_sky(cond, d_lo, el_lo, noise, cover, fp_lo).astype(np.float32), (w, h),
                     interpolation=cv2.INTER_LINEAR)
    l_sky_mean = float(cond.sky_radiance_w_m2sr(np.radians(30.0)))
    # ground plane below the horizon
    h_m = max(float(camera.position_enu_m[2]), 2.0)
    mottle_lo = np.zeros(el_lo.shape, np.float32)
    dn = np.nonzero(el_lo < -1e-4)
    sin_lo = -d_lo[..., 2][dn]
    r_lo = h_m / sin_lo
    mottle_lo[dn] = 3.0 * noise.fbm(d_lo[..., 0][dn] * r_lo / 25.0, d_lo[..., 1][dn] * r_lo / 25.0,
                                    r_lo * fp_lo / np.maximum(sin_lo, 1e-3) / 25.0, 4)
    mottle_k = cv2.resize(mottle_lo, (w, h), interpolation=cv2.INTER_LINEAR)
    down = np.nonzero(el < -1e-4)
    sin_dep = -d[..., 2][down]
    ground_m = h_m / sin_dep
    t_ground = cond.surface_k(0.8, sky_view=1.0) + mottle_k[down]
    rad[down] = _seen(cond, t_ground, ground_m, l_sky_mean)
    # skyline buildings, in front of the ground beyond them
    (rows, cols), dist_m, wall_k, windows = _skyline(rng, el, az)
    horiz_ground = np.full(el.shape, np.inf, np.float32)
    horiz_ground[down] = ground_m * np.hypot(d[..., 0][down], d[..., 1][down])
    front = np.nonzero(dist_m < horiz_ground[rows, cols])[0]
    on = (rows[front], cols[front])
    skyline_m = np.full(el.shape, np.inf, np.float32)
    skyline_m[on] = dist_m[front]
    t_wall = cond.surface_k(0.6, sky_view=0.5) + 2.0 + wall_k[front]  # heated buildings leak heat
    slant_m = dist_m[front] / np.maximum(np.cos(el[on]), 1e-3)
    walls = _seen(cond, t_wall, slant_m, l_sky_mean)
    l_glass = GLASS_EMISSIVITY * band_radiance_w_m2sr(t_wall - 1.0) + (1 - GLASS_EMISSIVITY) * l_sky_mean
    tau = cond.transmission(slant_m)
    glass = tau * l_glass + (1 - tau) * band_radiance_w_m2sr(cond.air_k)
    rad[on] = np.where(windows[front], glass, walls)
    if scenery:  # below the horizon only, nearer than the skyline
        sc = render_scenery(camera, d, seed, skyline_m)
        refl = sc.reflectance.astype(float)
        b, g, r = refl[:, 0], refl[:, 1], refl[:, 2]
        vegetation = g > 1.3 * np.maximum(b, r)
        absorptance = np.clip(1.0 - 1.6 * refl.mean(axis=1), 0.3, 0.97)
        t_sc = cond.surface_k(absorptance, vegetation, sky_view=0.8) + 3.0 * sc.lit  # lit rooms are heated
        rad[sc.mask] = _seen(cond, t_sc, sc.range_m, l_sky_mean)
    return np.ascontiguousarray(rad, dtype=np.float32)
