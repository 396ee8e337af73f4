"""Site ENU <-> SAPIENT WGS84 locations with their errors (pure numpy + pymap3d).

A SAPIENT ``Location`` in ``LAT_LNG_DEG_M`` / ``WGS84_E`` gives x = longitude (deg east),
y = latitude (deg), z = height above the WGS84 ellipsoid (m, like the site origin's
``alt_m``), and ``x_error`` / ``y_error`` / ``z_error`` in the same units. uavfuse states
**1-sigma** errors: the square roots of the ENU covariance's diagonal, turned into
degrees with the local metres-per-degree (a few metres around a city site, where the
curvature over the error is negligible).
"""

from __future__ import annotations

import numpy as np

from common.geodesy import enu2geodetic, geodetic2enu

__all__ = ["enu_to_location_deg", "location_to_enu_m", "metres_per_deg"]


def metres_per_deg(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float]:
    """(metres per degree of longitude east, metres per degree of latitude north) at a point."""
    d = 1e-4
    e = geodetic2enu(lat_deg, lon_deg + d, alt_m, lat_deg, lon_deg, alt_m)[0] / d
    n = geodetic2enu(lat_deg + d, lon_deg, alt_m, lat_deg, lon_deg, alt_m)[1] / d
    return float(e), float(n)


def enu_to_location_deg(p_enu_m, cov_enu_m2, origin) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 3) ENU m and covariances (N, 9) or None -> (lon, lat, alt) (N, 3) and 1-sigma errors (N, 3).

    ``origin`` has ``lat_deg``, ``lon_deg``, ``alt_m``. Errors: (deg lon, deg lat, m); NaN where
    no covariance is given.
    """
    p = np.atleast_2d(np.asarray(p_enu_m, float))
    lla = np.atleast_2d(enu2geodetic(p, origin.lat_deg, origin.lon_deg, origin.alt_m))  # (N, 3) lat, lon, alt
    out = np.stack([lla[:, 1], lla[:, 0], lla[:, 2]], axis=1)
    err = np.full_like(out, np.nan)
    if cov_enu_m2 is not None:
        c = np.asarray(cov_enu_m2, float).reshape(-1, 3, 3)
        sd = np.sqrt(np.clip(np.stack([c[:, 0, 0], c[:, 1, 1], c[:, 2, 2]], axis=1), 0.0, None))
        m_e, m_n = metres_per_deg(origin.lat_deg, origin.lon_deg, origin.alt_m)
        err = np.stack([sd[:, 0] / m_e, sd[:, 1] / m_n, sd[:, 2]], axis=1)
    return out, err


def location_to_enu_m(lon_deg, lat_deg, alt_m, origin) -> np.ndarray:
    """A WGS84 point -> site ENU metres, (3,)."""
    return np.asarray(geodetic2enu(lat_deg, lon_deg, alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m), float)
