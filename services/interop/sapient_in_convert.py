"""Third-party SAPIENT DetectionReports -> uavfuse ``RadarDetection`` entries (pure numpy + pymap3d).

A report's position is either a ``Location`` (WGS84 latitude/longitude, degrees or radians,
errors in the same units; ``z`` above the ellipsoid, else the sensor's height) or a
``RangeBearing`` from the node (azimuth from true north, elevation, range; degrees or
radians, metres or kilometres). Both become the site ENU point and covariance fusion uses,
plus the range/azimuth/elevation from the configured sensor position that a
``RadarDetection`` carries:

* Location: ENU by ``pymap3d.geodetic2enu``; covariance diagonal from the stated 1-sigma
  errors (``default_error_m`` where a report states none); range/az/el from the sensor, with
  sigma_range = sigma_horizontal, sigma_az = sigma_horizontal / range, sigma_el = sigma_up / range.
* RangeBearing: ENU and covariance by the radar measurement model
  (:class:`common.radar_model.RadarGeometry`, the one fusion and the simulator share), the
  stated errors (defaults: ``default_error_m``, 1 degree) as independent sigmas.

Radial velocity is the ENU velocity (if reported) along the line of sight, else 0; SNR is not
in SAPIENT and is sent as 0 dB; class scores come from :func:`services.interop.taxonomy.our_scores`.
Errors must be 1-sigma: a node that states 2-sigma or 95 % errors should be configured with its
own scale (``error_scale``). All of one flush is converted in one vectorised call.
"""

from __future__ import annotations

import math

import numpy as np

from common.geodesy import geodetic2enu
from common.radar_model import RadarGeometry
from services.interop.errors import InvalidValue
from services.interop.sapient_geo import metres_per_deg
from services.interop.sapient_pb.bsi_flex_335_v2_0 import location_pb2, range_bearing_pb2
from services.interop.taxonomy import our_scores

__all__ = ["to_radar_detections"]

L = location_pb2
RB = range_bearing_pb2
_DEG_RB = (RB.RANGE_BEARING_COORDINATE_SYSTEM_DEGREES_M, RB.RANGE_BEARING_COORDINATE_SYSTEM_DEGREES_KM)
_KM_RB = (RB.RANGE_BEARING_COORDINATE_SYSTEM_DEGREES_KM, RB.RANGE_BEARING_COORDINATE_SYSTEM_RADIANS_KM)
MIN_STD = 1e-4


def _location_rows(reports, origin, default_error_m: float, scale: float):
    """(N, 3) lat, lon, alt and (N, 3) 1-sigma errors in metres for Location reports."""
    m_e, m_n = metres_per_deg(origin.lat_deg, origin.lon_deg, origin.alt_m)
    lla, sd = [], []
    for dr in reports:
        loc = dr.location
        if loc.coordinate_system == L.LOCATION_COORDINATE_SYSTEM_LAT_LNG_RAD_M:
            k = 180.0 / math.pi
        elif loc.coordinate_system == L.LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M:
            k = 1.0
        else:
            raise InvalidValue("location must be latitude/longitude (UTM is not supported)")
        if loc.datum == L.LOCATION_DATUM_WGS84_G:
            raise InvalidValue("location datum WGS84 geoid heights are not supported (give ellipsoid heights)")
        lla.append((loc.y * k, loc.x * k, loc.z if loc.HasField("z") else math.nan))
        sd.append((loc.x_error * k * m_e if loc.HasField("x_error") else default_error_m,
                   loc.y_error * k * m_n if loc.HasField("y_error") else default_error_m,
                   loc.z_error if loc.HasField("z_error") else default_error_m))
    return np.array(lla, float), np.maximum(np.array(sd, float) * scale, MIN_STD)


def to_radar_detections(reports, geom: RadarGeometry, origin, default_error_m: float = 5.0,
                        error_scale: float = 1.0) -> list[dict]:
    """DetectionReport messages -> ``RadarDetection`` fields (dicts), in order.

    Raises :class:`InvalidValue` for a report whose position cannot be used (UTM, geoid heights,
    a range/bearing not from true north, a point over 1000 km away).
    """
    out: list[dict | None] = [None] * len(reports)
    locs = [i for i, dr in enumerate(reports) if dr.WhichOneof("location_oneof") == "location"]
    if locs:
        lla, sd = _location_rows([reports[i] for i in locs], origin, default_error_m, error_scale)
        alt = np.where(np.isnan(lla[:, 2]), geom.position_enu_m[2] + origin.alt_m, lla[:, 2])
        p = np.atleast_2d(geodetic2enu(lla[:, 0], lla[:, 1], alt, origin.lat_deg, origin.lon_deg, origin.alt_m))
        rae = geom.enu_to_rae(p)
        for j, i in enumerate(locs):
            r = max(float(rae[j, 0]), 1.0)
            sh = float(math.hypot(sd[j, 0], sd[j, 1]) / math.sqrt(2))
            out[i] = _fields(reports[i], geom, p[j], np.diag(sd[j] ** 2), rae[j], (sh, sh / r, sd[j, 2] / r))
    for i, dr in enumerate(reports):
        if out[i] is not None:
            continue
        rb = dr.range_bearing
        if rb.datum not in (RB.RANGE_BEARING_DATUM_TRUE, RB.RANGE_BEARING_DATUM_UNSPECIFIED):
            raise InvalidValue("range_bearing must be from true north")
        to_rad = math.radians if rb.coordinate_system in _DEG_RB else float
        km = 1000.0 if rb.coordinate_system in _KM_RB else 1.0
        rng, az, el = rb.range * km, to_rad(rb.azimuth), to_rad(rb.elevation)
        if not rng > 0:
            raise InvalidValue("range_bearing needs a positive range")
        s_r = (rb.range_error * km if rb.HasField("range_error") else default_error_m) * error_scale
        s_a = (to_rad(rb.azimuth_error) if rb.HasField("azimuth_error") else math.radians(1.0)) * error_scale
        s_e = (to_rad(rb.elevation_error) if rb.HasField("elevation_error") else math.radians(1.0)) * error_scale
        stds = (max(s_r, MIN_STD), max(s_a, MIN_STD), max(s_e, MIN_STD))
        p = geom.rae_to_enu(rng, az, el)
        cov = geom.covariance_enu(rng, az, el, stds[0], stds[1], stds[2])
        out[i] = _fields(dr, geom, p, cov, (rng, az, el), stds)
    return out  # type: ignore[return-value]


def _fields(dr, geom: RadarGeometry, p_enu, cov, rae, stds) -> dict:
    p = [float(v) for v in np.asarray(p_enu).ravel()]
    if max(abs(v) for v in p) > 1e6:
        raise InvalidValue("detection over 1000 km from the site origin")
    rng, az, el = (float(v) for v in rae)
    v_r = 0.0
    if dr.WhichOneof("velocity_oneof") == "enu_velocity":
        v = dr.enu_velocity
        los = np.asarray(p) - geom.position_enu_m
        n = float(np.linalg.norm(los))
        if n > 0:
            v_r = float(np.dot([v.east_rate, v.north_rate, v.up_rate], los) / n)
    az = (az + math.pi) % (2 * math.pi) - math.pi
    return {"range_m": rng, "az_rad": az, "el_rad": max(min(el, 1.5708), -1.5708), "range_std_m": float(stds[0]),
            "az_std_rad": min(float(stds[1]), 7.0), "el_std_rad": min(float(stds[2]), 7.0), "p_enu_m": p,
            "cov_enu_m2": [float(v) for v in np.asarray(cov).ravel()], "radial_velocity_mps": v_r, "snr_db": 0.0,
            "class_scores": our_scores(dr.classification)}
