"""Ground scenery below a rooftop camera's horizon: fields, roads, treelines, low buildings, poles.

What a camera on a 10-40 m roof looks down on, and the false-positive sources real cameras
meet there (treeline crowns and gaps, window grids, roof edges, road markings, lamp posts):

* the ground plane z = 0 (site ENU), fields on a rotated grid of blocks and roads, each field
  a crop with its rows, soil or grass, mottled by fractal noise;
* rings of objects around the camera, each a run of azimuth segments at one horizontal
  distance: far and near treelines (forest strips with domed crowns, ragged tops and a
  canopy seen from above), low buildings (facades with a window grid, flat or tiled roofs),
  and sparse lamp posts.

Every object is lower than the camera, so all of it lies below the horizon whatever the
camera's pitch, and nothing above the horizon changes. Each pixel's ray (a camera-model
pixel centre) is cast against the ground, every ring and the skyline's distance; the nearest
hit wins. Textures are value-noise fractals in metres whose octaves fade once finer than the
pixel's footprint, so distant ground is smooth instead of aliased. Haze and lighting are
the caller's (:func:`simulators.backgrounds.build_background` treats scenery like the
skyline); this module returns reflectances and ranges. Deterministic: its own random stream
from the background seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.camera_model import PinholeCamera

__all__ = ["Scenery", "render_scenery"]

_STREAM = 0x5CE7E  # second word of the scenery's seed: independent of the sky's stream
_BINS = 4096  # azimuth bins of the object rings (0.09 deg)
GRASS, CROP_GREEN, CROP_YELLOW, SOIL = (0.07, 0.17, 0.11), (0.06, 0.20, 0.12), (0.12, 0.28, 0.32), (0.10, 0.15, 0.20)
ASPHALT, TREE, POLE = (0.15, 0.15, 0.16), (0.045, 0.11, 0.065), (0.09, 0.09, 0.10)
ROOF_TILE, ROOF_FLAT, FACADE = (0.10, 0.12, 0.24), (0.22, 0.22, 0.23), (0.24, 0.26, 0.29)
FIELD_COLOURS = np.array([GRASS, CROP_GREEN, CROP_YELLOW, SOIL, GRASS, CROP_YELLOW], np.float64)


@dataclass(frozen=True)
class Scenery:
    """What the below-horizon rays hit.

    Attributes
    ----------
    mask : (H, W) bool, pixels whose nearest surface is scenery (not sky, not the skyline).
    reflectance : (M, 3) float32 BGR, relative to the clear-sky zenith radiance, for the
        ``mask`` pixels in row-major order.
    range_m : (M,) float32, line-of-sight distance to the hit, metres (for haze).
    lit : (M,) bool, lit windows (seen at night).
    """

    mask: np.ndarray
    reflectance: np.ndarray
    range_m: np.ndarray
    lit: np.ndarray


class _Noise:
    """Value noise on a 256 x 256 lattice (smoothstep-bilinear) and its fractal sum."""

    def __init__(self, rng: np.random.Generator):
        self.table = rng.random(256 * 256).astype(np.float32)

    def cell(self, i, j) -> np.ndarray:
        """Uniform [0, 1) value of integer lattice cells (a hash)."""
        return self.table[((np.asarray(j).astype(np.int32) & 255) << 8) | (np.asarray(i).astype(np.int32) & 255)]

    def __call__(self, x, y) -> np.ndarray:
        xi, yi = np.floor(x), np.floor(y)
        fx, fy = (x - xi).astype(np.float32), (y - yi).astype(np.float32)
        fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
        a, b = self.cell(xi, yi), self.cell(xi + 1, yi)
        c, d = self.cell(xi, yi + 1), self.cell(xi + 1, yi + 1)
        return a + (b - a) * fx + (c - a) * fy + (a - b - c + d) * fx * fy

    def fbm(self, x, y, footprint, octaves: int = 5) -> np.ndarray:
        """Fractal noise in about [-0.5, 0.5]; ``footprint`` (cells per pixel) fades fine octaves."""
        x, y, footprint = np.broadcast_arrays(x, y, footprint)
        total, amp, f = np.zeros(x.shape, np.float32), 1.0, 1.0
        for k in range(octaves):
            fade = np.clip(1.0 / (2.0 * f * footprint) - 1.0, 0.0, 1.0).astype(np.float32)
            on = np.nonzero(fade > 0)[0] if fade.ndim == 1 else None
            if on is not None and len(on) == 0:
                break  # this octave and finer ones are below every pixel's footprint
            if on is None or len(on) == len(fade):
                total += amp * fade * (self(x * f + 17.3 * k, y * f + 31.7 * k) - 0.5)
            else:
                total[on] += amp * fade[on] * (self(x[on] * f + 17.3 * k, y[on] * f + 31.7 * k) - 0.5)
            amp, f = amp * 0.5, f * 2.0
        return total / (2.0 - 2.0 ** (1 - octaves))


@dataclass(frozen=True)
class _Ring:
    """Objects at one distance per azimuth bin (kind: "trees", "buildings" or "poles")."""

    kind: str
    present: np.ndarray  # (_BINS,) bool
    dist_m: np.ndarray  # horizontal distance of the front face
    height_m: np.ndarray
    depth_m: np.ndarray  # extent away from the camera
    shade: np.ndarray  # reflectance factor
    style: np.ndarray  # buildings: 0 flat roof, 1 tiled; trees: crown width, metres
    ident: np.ndarray  # segment number (window and crown hashes)


def _ring(rng, kind: str, dist_m, width_m, height_m, depth_m, p_present: float, camera_h_m: float) -> _Ring:
    arrays = {k: np.zeros(_BINS) for k in ("dist_m", "height_m", "depth_m", "shade", "style", "ident")}
    present = np.zeros(_BINS, bool)
    i, seg = 0, 0
    while i < _BINS:
        d = float(rng.uniform(*dist_m))
        n = max(1, round(float(rng.uniform(*width_m)) / d / (2 * np.pi / _BINS)))
        present[i:i + n] = rng.random() < p_present
        top = min(float(rng.uniform(*height_m)), 0.85 * camera_h_m)  # lower than the camera
        for k, v in (("dist_m", d), ("height_m", top), ("depth_m", rng.uniform(*depth_m)),
                     ("shade", rng.uniform(0.7, 1.3)), ("ident", seg),
                     ("style", rng.uniform(4.0, 9.0) if kind == "trees" else float(rng.random() < 0.5))):
            arrays[k][i:i + n] = v
        i, seg = i + n, seg + 1
    return _Ring(kind, present, **arrays)


def _rings(rng, camera_h_m: float) -> list[_Ring]:
    return [
        _ring(rng, "trees", (500, 1800), (60, 400), (10, 24), (40, 200), 0.6, camera_h_m),
        _ring(rng, "buildings", (90, 700), (10, 45), (5, 22), (10, 30), 0.55, camera_h_m),
        _ring(rng, "trees", (60, 400), (20, 160), (8, 20), (10, 60), 0.35, camera_h_m),
        _ring(rng, "poles", (25, 150), (0.25, 0.3), (6, 10), (0.25, 0.3), 0.02, camera_h_m),
    ]


def _ground(noise: _Noise, rng, e_m, n_m, footprint_m) -> np.ndarray:
    """(N, 3) reflectance of the ground at (e_m, n_m): blocks of fields between roads."""
    th = rng.uniform(0, np.pi / 2)
    a = e_m * np.cos(th) + n_m * np.sin(th)
    b = -e_m * np.sin(th) + n_m * np.cos(th)
    block_m, road_m, field_m = rng.uniform(150, 260), rng.uniform(6, 10), rng.uniform(40, 90, 2)
    fa, fb = np.floor(a / field_m[0]), np.floor(b / field_m[1])
    kind = (noise.cell(fa + 101, fb + 57) * len(FIELD_COLOURS)).astype(int)
    col = FIELD_COLOURS[kind]
    # crop rows along a or b (per field), 1.5-3 m apart, gone where a pixel covers several rows
    row_m = 1.5 + 1.5 * noise.cell(fa + 7, fb + 3)
    along = np.where(noise.cell(fa + 11, fb + 13) < 0.5, a, b)
    rows = np.clip(row_m / (2 * footprint_m) - 1.0, 0, 1) * 0.25 * np.sin(2 * np.pi * along / row_m)
    rows *= (kind == 1) | (kind == 2) | (kind == 5)
    mottle = noise.fbm(e_m / 9.0, n_m / 9.0, footprint_m / 9.0) + 0.4 * noise.fbm(e_m / 60.0, n_m / 60.0,
                                                                                   footprint_m / 60.0, 3)
    col = col * (1.0 + 0.9 * mottle + rows)[:, None]
    # roads: the block grid, asphalt with a dashed centre line
    ra, rb = np.mod(a, block_m), np.mod(b, block_m)
    road = (ra < road_m) | (rb < road_m)
    off = np.where(ra < road_m, ra, rb) - road_m / 2
    dash = (np.abs(off) < 0.12) & (np.mod(np.where(ra < road_m, b, a), 9.0) < 3.0)
    line = np.clip(0.24 / footprint_m, 0, 1) * dash
    r = np.nonzero(road)[0]
    asphalt = np.asarray(ASPHALT) * (1.0 + 0.3 * noise.fbm(e_m[r] / 3.0, n_m[r] / 3.0, footprint_m[r] / 3.0, 3))[:, None]
    col[r] = asphalt * (1 - line[r, None]) + 0.55 * line[r, None]
    return col


def _ring_hits(noise: _Noise, ring: _Ring, az, slope, h_m, fp_rad, depth):
    """Rays that hit one ring nearer than ``depth``: (indices, horizontal range m, reflectance, lit)."""
    ib = ((az + np.pi) / (2 * np.pi) * _BINS).astype(np.int64) % _BINS
    D, H, L = ring.dist_m[ib], ring.height_m[ib], ring.depth_m[ib]
    z_front = h_m - D * slope  # height of the ray over the front face
    r_top = (h_m - H) / slope  # where the ray comes down to the top
    cand = ring.present[ib] & (D < depth) & (z_front >= 0) & ((z_front < H + 1.5) | (r_top <= D + L))
    idx = np.nonzero(cand)[0]  # textures only where the ring may be seen
    ib, D, H, L, z_front, r_top, a, sl = ib[idx], D[idx], H[idx], L[idx], z_front[idx], r_top[idx], az[idx], slope[idx]
    lat_m = a * D  # arc length along the front, metres
    col = np.zeros((len(idx), 3))
    lit = np.zeros(len(idx), bool)
    fp = np.maximum(D * fp_rad, 1e-3)  # metres per pixel at the front face
    if ring.kind == "trees":
        cw = ring.style[ib]
        u = np.mod(lat_m / cw + 0.37 * ring.ident[ib], 1.0) - 0.5
        crown = np.sqrt(np.clip(1.0 - 4.0 * u * u, 0.0, 1.0))
        top = H * (0.72 + 0.28 * crown) + 2.5 * noise.fbm(lat_m / 2.0, ring.ident[ib], fp / 2.0, 3)
        leaf = noise.fbm(lat_m / 1.2, z_front / 1.2, fp / 1.2, 4)
        ragged = leaf + 0.6 * np.clip((top - z_front) / 1.5, 0, 1) > 0.05  # gaps in the top of the crowns
        face = (z_front < top) & ragged
        roof = ~face & (z_front >= top) & (r_top >= D) & (r_top <= D + L)
        shadow = 0.55 + 0.45 * np.clip(z_front / np.maximum(top, 1), 0, 1)
        col[:] = np.asarray(TREE) * ((1.0 + 1.6 * leaf) * shadow * ring.shade[ib])[:, None]
        canopy = noise.fbm(lat_m / 2.5, r_top / 2.5, np.maximum(r_top * fp_rad / np.sqrt(sl), 1e-3) / 2.5, 4)
        col[roof] = np.asarray(TREE)[None] * (1.25 + 1.8 * canopy[roof, None]) * ring.shade[ib][roof, None]
    elif ring.kind == "buildings":
        face = z_front < H
        roof = ~face & (r_top >= D) & (r_top <= D + L)
        pitch_m = 2.6 + 1.2 * noise.cell(ring.ident[ib], 5)
        win = (np.mod(z_front, 3.0) > 0.9) & (np.mod(z_front, 3.0) < 2.3) & (np.mod(lat_m, pitch_m) < 1.3)
        win &= z_front < H - 0.8
        sharp = np.clip(0.8 / fp - 0.4, 0, 1)  # windows blur into the facade at range
        col[:] = np.asarray(FACADE) * (ring.shade[ib] * (1.0 - 0.55 * win * sharp))[:, None]
        cell = noise.cell(np.floor(lat_m / pitch_m) + 13 * ring.ident[ib], np.floor(z_front / 3.0))
        lit = face & win & (cell < 0.35)
        tiled = ring.style[ib] > 0.5
        fp_top = np.maximum(r_top * fp_rad, 1e-3)
        tile_rows = np.clip(0.35 / fp_top - 1, 0, 1) * np.sin(2 * np.pi * r_top / 0.35)
        half = np.where(r_top - D < 0.5 * L, 1.15, 0.8)  # the two slopes of a tiled roof, lit differently
        flat = 1 + 0.6 * noise.fbm(lat_m / 2, r_top / 2, fp_top / 2, 3)
        rcol = np.where(tiled[:, None], np.asarray(ROOF_TILE) * (half * (1 + 0.2 * tile_rows))[:, None],
                        np.asarray(ROOF_FLAT) * flat[:, None])
        rcol[(r_top - D) < 0.5] *= 0.6  # parapet / eaves
        col[roof] = rcol[roof] * ring.shade[ib][roof, None]
    else:  # lamp posts: a pole with a brighter lamp head
        face = z_front < H
        roof = np.zeros(len(idx), bool)
        col[:] = np.asarray(POLE) * np.where(z_front > H - 0.4, 3.0, 1.0)[:, None]
    hit = face | roof
    return idx[hit], np.where(face, D, r_top)[hit], col[hit], lit[hit]


def render_scenery(camera: PinholeCamera, dirs_enu: np.ndarray, seed: int, skyline_m: np.ndarray) -> Scenery:
    """Cast every below-horizon pixel ray against the scenery.

    Parameters
    ----------
    camera : the camera model (height above the ground = ``position_enu_m[2]``, at least 2 m).
    dirs_enu : (H, W, 3) unit ray directions of the pixel centres, ENU.
    seed : background variant seed (the scenery's layout and textures).
    skyline_m : (H, W) horizontal distance of the skyline building each pixel sees, metres
        (inf where it sees sky): scenery behind it stays hidden.
    """
    rng = np.random.default_rng([int(seed), _STREAM])
    noise = _Noise(rng)
    ground_rng = np.random.default_rng(rng.integers(1 << 62))
    h_m = max(float(camera.position_enu_m[2]), 2.0)
    below = dirs_enu[..., 2] < -1e-5
    d = dirs_enu[below].astype(np.float64)
    horiz = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    slope = -d[:, 2] / horiz  # tan of the depression angle: metres down per metre out
    az = np.arctan2(d[:, 0], d[:, 1])
    fp_rad = 1.0 / camera.focal_px  # one pixel's angle
    r_ground = h_m / slope
    slant_g = r_ground / horiz
    fp_ground = slant_g * fp_rad / np.sqrt(-d[:, 2])  # metres per pixel on the ground (foreshortened)
    depth = np.minimum(r_ground, skyline_m[below])  # nearest surface so far (ground or skyline)
    col = np.zeros((len(d), 3))
    lit = np.zeros(len(d), bool)
    ground = np.ones(len(d), bool)
    for ring in _rings(rng, h_m)[::-1]:  # near rings first: they hide the far ones
        idx, r_m, c, lt = _ring_hits(noise, ring, az, slope, h_m, fp_rad, depth)
        near = r_m < depth[idx]
        idx = idx[near]
        depth[idx], col[idx], lit[idx], ground[idx] = r_m[near], c[near], lt[near], False
    g = np.nonzero(ground & (r_ground <= depth))[0]  # the ground is what these rays see
    e_m = camera.position_enu_m[0] + d[g, 0] / horiz[g] * r_ground[g]
    n_m = camera.position_enu_m[1] + d[g, 1] / horiz[g] * r_ground[g]
    col[g] = _ground(noise, ground_rng, e_m, n_m, fp_ground[g])
    sky_line = skyline_m[below]
    mine = depth < sky_line  # nearer than the skyline building (or the skyline is sky there)
    mask = np.zeros(below.shape, bool)
    mask[below] = mine
    return Scenery(mask, np.clip(col[mine], 0.0, 1.5).astype(np.float32),
                   (depth[mine] / horiz[mine]).astype(np.float32), lit[mine])
