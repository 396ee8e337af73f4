"""Frames: WGS84 <-> site ENU, and spherical (range, azimuth, elevation) <-> ENU.

Conventions (as pymap3d, which does the work): ENU is x east, y north, z up, metres;
azimuth is clockwise from north, elevation above the local horizontal, radians.
Pure numpy; no I/O.
"""

from __future__ import annotations

import numpy as np
import pymap3d

__all__ = ["geodetic2enu", "enu2geodetic", "enu2aer", "aer2enu", "aer2enu_jacobian"]


def geodetic2enu(lat_deg, lon_deg, alt_m, origin_lat_deg, origin_lon_deg, origin_alt_m) -> np.ndarray:
    """WGS84 geodetic point(s) -> site ENU metres, shape (..., 3)."""
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, origin_lat_deg, origin_lon_deg, origin_alt_m)
    return np.stack([np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)], axis=-1)


def enu2geodetic(p_enu_m, origin_lat_deg, origin_lon_deg, origin_alt_m) -> np.ndarray:
    """Site ENU metres (..., 3) -> WGS84 (lat_deg, lon_deg, alt_m), shape (..., 3)."""
    p = np.asarray(p_enu_m, float)
    lat, lon, alt = pymap3d.enu2geodetic(p[..., 0], p[..., 1], p[..., 2], origin_lat_deg, origin_lon_deg, origin_alt_m)
    return np.stack([np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)], axis=-1)


def enu2aer(p_enu_m) -> np.ndarray:
    """ENU offset(s) (..., 3) metres -> (az_rad, el_rad, range_m), shape (..., 3)."""
    p = np.asarray(p_enu_m, float)
    az, el, r = pymap3d.enu2aer(p[..., 0], p[..., 1], p[..., 2], deg=False)
    return np.stack([np.asarray(az, float), np.asarray(el, float), np.asarray(r, float)], axis=-1)


def aer2enu(az_rad, el_rad, range_m) -> np.ndarray:
    """(az_rad, el_rad, range_m) -> ENU offset metres, shape (..., 3)."""
    e, n, u = pymap3d.aer2enu(az_rad, el_rad, range_m, deg=False)
    return np.stack([np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)], axis=-1)


def aer2enu_jacobian(az_rad: float, el_rad: float, range_m: float) -> np.ndarray:
    """d(e, n, u) / d(az, el, range) at one point, shape (3, 3), columns in that order."""
    sa, ca = np.sin(az_rad), np.cos(az_rad)
    se, ce = np.sin(el_rad), np.cos(el_rad)
    r = range_m
    # e = r ce sa, n = r ce ca, u = r se
    return np.array(
        [
            [r * ce * ca, -r * se * sa, ce * sa],
            [-r * ce * sa, -r * se * ca, ce * ca],
            [0.0, r * ce, se],
        ]
    )
