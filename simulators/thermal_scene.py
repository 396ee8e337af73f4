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

Two steps, so that many light levels reuse one view: :func:`scene_geometry` (what each
pixel sees: cloud cover, ground, skyline, scenery, their ranges and surface kinds; per
camera, weather, variant and scenery) and :func:`scene_radiance` (those surfaces at the
conditions' temperatures). The smooth parts (sky, clouds, the ground's mottling) are
computed every ``_SMOOTH_STEP`` pixels and upsampled; edges (skyline, horizon, scenery) at
full resolution. Deterministic: the thermal background has its own random stream from the
variant seed.
"""

from __future__ import annotations

from dataclasses import dataclass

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

__all__ = ["SceneGeometry", "build_thermal_background", "direction_elevation_rad", "scene_geometry",
           "scene_radiance"]

_STREAM = 0x7E4A1  # second word of the thermal background's seed
_BINS = 720  # skyline azimuth bins (0.5 deg)
_SMOOTH_STEP = 4  # sky, clouds and ground mottle are computed on a grid this many pixels apart
GLASS_EMISSIVITY = 0.85
SURFACE_EMISSIVITY = 0.93


def direction_elevation_rad(dirs_enu: np.ndarray) -> np.ndarray:
    """Elevation of unit ENU directions (..., 3) above the horizontal, radians."""
    return np.arcsin(np.clip(dirs_enu[..., 2], -1.0, 1.0))


@dataclass(frozen=True)
class SceneGeometry:
    """What every pixel of one camera sees, independent of temperatures.

    Attributes
    ----------
    size_px : (W, H) of the image.
    el_lo_rad, cloud_lo : (h, w) elevation and cloud cover (0..1) on the coarse grid.
    cloud_height_m : the cloud layer's height above the site, metres.
    ground : (rows, cols) of the ground-plane pixels; ground_m, mottle_k their range (m) and
        temperature texture (K).
    walls : (rows, cols) of the skyline's pixels; wall_m (slant range, m), wall_k (offset, K)
        and windows (bool) for each.
    scenery : (rows, cols), range_m, absorptance, vegetation, lit of the scenery's pixels, or None.
    """

    size_px: tuple[int, int]
    el_lo_rad: np.ndarray
    cloud_lo: np.ndarray
    cloud_height_m: float
    ground: tuple[np.ndarray, np.ndarray]
    ground_m: np.ndarray
    mottle_k: np.ndarray
    walls: tuple[np.ndarray, np.ndarray]
    wall_m: np.ndarray
    wall_k: np.ndarray
    windows: np.ndarray
    scenery: tuple | None


def _clouds(d, el, noise: _Noise, cover: float, fp_rad: float, h_m: float) -> np.ndarray:
    """Cover (0..1) of a cloud layer ``h_m`` up seen along unit directions ``d`` (..., 3)."""
    c = np.zeros(el.shape, np.float32)
    up = np.nonzero(el > np.radians(0.3))
    if cover > 0 and len(up[0]):
        dz = d[..., 2][up]
        reach_m = h_m / dz  # slant range to the cloud layer
        cells_m = 900.0
        n = noise.fbm(d[..., 0][up] * reach_m / cells_m, d[..., 1][up] * reach_m / cells_m,
                      reach_m * fp_rad / dz / cells_m, 5) + 0.5
        c[up] = np.clip((n - (1.0 - cover)) * 3.0, 0.0, 1.0)
    return c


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


def scene_geometry(camera: PinholeCamera, weather: str, seed: int, scenery: bool = False) -> SceneGeometry:
    """What each pixel of ``camera`` sees (see :class:`SceneGeometry`); ``weather`` sets the cloud cover."""
    rng = np.random.default_rng([int(seed), _STREAM])
    noise = _Noise(rng)
    d = pixel_dirs_enu(camera)
    el = direction_elevation_rad(d)
    az = np.arctan2(d[..., 0], d[..., 1])
    h, w = el.shape
    fp_rad = 1.0 / camera.focal_px
    cover = float(rng.uniform(*CLOUD_COVER[weather]))
    lo_wh = (max(1, w // _SMOOTH_STEP), max(1, h // _SMOOTH_STEP))
    d_lo = cv2.resize(d, lo_wh, interpolation=cv2.INTER_AREA)
    d_lo /= np.linalg.norm(d_lo, axis=-1, keepdims=True)
    el_lo = direction_elevation_rad(d_lo)
    fp_lo = fp_rad * w / lo_wh[0]
    cloud_lo = _clouds(d_lo, el_lo, noise, cover, fp_lo, CLOUD_HEIGHT_M[weather])
    # the ground plane below the horizon, its temperature texture from the coarse grid
    h_m = max(float(camera.position_enu_m[2]), 2.0)
    mottle_lo = np.zeros(el_lo.shape, np.float32)
    dn = np.nonzero(el_lo < -1e-4)
    sin_lo = -d_lo[..., 2][dn]
    r_lo = h_m / sin_lo
    mottle_lo[dn] = 3.0 * noise.fbm(d_lo[..., 0][dn] * r_lo / 25.0, d_lo[..., 1][dn] * r_lo / 25.0,
                                    r_lo * fp_lo / np.maximum(sin_lo, 1e-3) / 25.0, 4)
    down = np.nonzero(el < -1e-4)
    ground_m = (h_m / -d[..., 2][down]).astype(np.float32)
    mottle_k = cv2.resize(mottle_lo, (w, h), interpolation=cv2.INTER_LINEAR)[down]
    # skyline buildings, in front of the ground beyond them
    (rows, cols), dist_m, wall_k, windows = _skyline(rng, el, az)
    horiz_ground = np.full(el.shape, np.inf, np.float32)
    horiz_ground[down] = ground_m * np.hypot(d[..., 0][down], d[..., 1][down])
    front = np.nonzero(dist_m < horiz_ground[rows, cols])[0]
    on = (rows[front], cols[front])
    sc_out = None
    if scenery:  # below the horizon only, nearer than the skyline
        skyline_m = np.full(el.shape, np.inf, np.float32)
        skyline_m[on] = dist_m[front]
        sc = render_scenery(camera, d, seed, skyline_m)
        refl = sc.reflectance.astype(float)
        vegetation = refl[:, 1] > 1.3 * np.maximum(refl[:, 0], refl[:, 2])  # green: leaves and grass
        absorptance = np.clip(1.0 - 1.6 * refl.mean(axis=1), 0.3, 0.97)
        sc_out = (np.nonzero(sc.mask), sc.range_m, absorptance, vegetation, sc.lit)
    return SceneGeometry((w, h), el_lo, cloud_lo, CLOUD_HEIGHT_M[weather], down, ground_m, mottle_k, on,
                         dist_m[front] / np.maximum(np.cos(el[on]), 1e-3), wall_k[front], windows[front], sc_out)


def _seen(cond: ThermalConditions, t_k, range_m, l_reflected) -> np.ndarray:
    """Radiance of opaque surfaces at ``t_k`` seen over ``range_m`` (emission, reflection, path)."""
    tau = cond.transmission(range_m)
    l_surf = SURFACE_EMISSIVITY * band_radiance_w_m2sr(t_k) + (1 - SURFACE_EMISSIVITY) * l_reflected
    return tau * l_surf + (1 - tau) * band_radiance_w_m2sr(cond.air_k)


def scene_radiance(geom: SceneGeometry, cond: ThermalConditions) -> np.ndarray:
    """(H, W) float32 band radiance of a scene's geometry at the conditions' temperatures, W m^-2 sr^-1."""
    el = geom.el_lo_rad
    sky = cond.sky_radiance_w_m2sr(el) + geom.cloud_lo * (1.0 - cond.sky_emissivity(el)) * float(
        band_radiance_w_m2sr(cond.air_k_at(geom.cloud_height_m)))  # clouds: what the clear air lets through
    rad = cv2.resize(sky.astype(np.float32), geom.size_px, interpolation=cv2.INTER_LINEAR)
    l_sky_mean = float(cond.sky_radiance_w_m2sr(np.radians(30.0)))
    rad[geom.ground] = _seen(cond, cond.surface_k(0.8, sky_view=1.0) + geom.mottle_k, geom.ground_m, l_sky_mean)
    t_wall = cond.surface_k(0.6, sky_view=0.5) + 2.0 + geom.wall_k  # heated buildings leak heat
    walls = _seen(cond, t_wall, geom.wall_m, l_sky_mean)
    tau = cond.transmission(geom.wall_m)
    l_glass = GLASS_EMISSIVITY * band_radiance_w_m2sr(t_wall - 1.0) + (1 - GLASS_EMISSIVITY) * l_sky_mean
    rad[geom.walls] = np.where(geom.windows, tau * l_glass + (1 - tau) * band_radiance_w_m2sr(cond.air_k), walls)
    if geom.scenery is not None:
        pix, range_m, absorptance, vegetation, lit = geom.scenery
        t_sc = cond.surface_k(absorptance, vegetation, sky_view=0.8) + 3.0 * lit  # lit rooms are heated
        rad[pix] = _seen(cond, t_sc, range_m, l_sky_mean)
    return rad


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
    return scene_radiance(scene_geometry(camera, cond.weather, seed, scenery), cond)
