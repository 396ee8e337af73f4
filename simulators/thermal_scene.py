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

Deterministic: the thermal background has its own random stream from the variant seed.
"""

from __future__ import annotations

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
    """Buildings as azimuth intervals: (mask (H, W), distance m, wall offset K, window mask)."""
    widths = rng.integers(4, 30, _BINS)
    starts = np.concatenate([[0], np.cumsum(widths)])
    n_seg = int(np.searchsorted(starts, _BINS)) + 1
    seg_of_bin = np.searchsorted(starts[1:n_seg + 1], np.arange(_BINS), side="right")
    top_rad = np.radians(rng.uniform(-1.0, 1.0, n_seg) + rng.exponential(2.5, n_seg))[seg_of_bin]
    dist_m = rng.uniform(300.0, 3000.0, n_seg)[seg_of_bin]
    wall_k = rng.uniform(-2.0, 2.0, n_seg)[seg_of_bin]
    ib = ((az + np.pi) / (2 * np.pi) * _BINS).astype(np.int32) % _BINS
    mask = el < top_rad[ib]
    floors = np.mod(el * dist_m[ib] / 3.0, 1.0)  # 3 m floors, metres up the facade over its distance
    cols = np.mod(az * dist_m[ib] / 2.6, 1.0)  # 2.6 m window pitch
    windows = mask & (floors > 0.3) & (floors < 0.75) & (cols < 0.5) & (el < top_rad[ib] - 1.5 / dist_m[ib])
    return mask, dist_m[ib], wall_k[ib], windows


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
    fp_rad = 1.0 / camera.focal_px
    cover = float(rng.uniform(*CLOUD_COVER[cond.weather]))
    rad = _sky(cond, d, el, noise, cover, fp_rad)
    l_sky_mean = float(cond.sky_radiance_w_m2sr(np.radians(30.0)))
    # ground plane below the horizon
    h_m = max(float(camera.position_enu_m[2]), 2.0)
    down = np.nonzero(el < -1e-4)
    sin_dep = -d[..., 2][down]
    ground_m = np.full(el.shape, np.inf, np.float32)
    ground_m[down] = h_m / sin_dep
    horiz = np.hypot(d[..., 0][down], d[..., 1][down])
    e_m = d[..., 0][down] / sin_dep * h_m
    n_m = d[..., 1][down] / sin_dep * h_m
    fp_m = ground_m[down] * fp_rad / np.maximum(sin_dep, 1e-3)
    mottle_k = 3.0 * noise.fbm(e_m / 25.0, n_m / 25.0, fp_m / 25.0, 4)
    t_ground = cond.surface_k(0.8, sky_view=1.0) + mottle_k
    rad[down] = _seen(cond, t_ground, ground_m[down], l_sky_mean)
    # skyline buildings, in front of the ground beyond them
    bmask, dist_m, wall_k, windows = _skyline(rng, el, az)
    horiz_ground = np.full(el.shape, np.inf)
    horiz_ground[down] = ground_m[down] * horiz
    bmask &= dist_m < horiz_ground
    t_wall = cond.surface_k(0.6, sky_view=0.5) + 2.0 + wall_k  # heated buildings leak heat
    slant_m = dist_m / np.maximum(np.cos(el), 1e-3)
    walls = _seen(cond, t_wall, slant_m, l_sky_mean)
    l_glass = GLASS_EMISSIVITY * band_radiance_w_m2sr(t_wall - 1.0) + (1 - GLASS_EMISSIVITY) * l_sky_mean
    glass = cond.transmission(slant_m) * l_glass + (1 - cond.transmission(slant_m)) * band_radiance_w_m2sr(cond.air_k)
    rad = np.where(bmask, np.where(windows, glass, walls), rad)
    if scenery:  # below the horizon only, nearer than the skyline
        sc = render_scenery(camera, d, seed, np.where(bmask, dist_m, np.inf).astype(np.float32))
        refl = sc.reflectance.astype(float)
        b, g, r = refl[:, 0], refl[:, 1], refl[:, 2]
        vegetation = g > 1.3 * np.maximum(b, r)
        absorptance = np.clip(1.0 - 1.6 * refl.mean(axis=1), 0.3, 0.97)
        t_sc = cond.surface_k(absorptance, vegetation, sky_view=0.8) + 3.0 * sc.lit  # lit rooms are heated
        rad[sc.mask] = _seen(cond, t_sc, sc.range_m, l_sky_mean)
    return np.ascontiguousarray(rad, dtype=np.float32)
