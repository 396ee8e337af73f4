"""The site as map layers in site ENU metres: rooftops, coverage fans, zones (pure; no I/O).

Everything the browser draws before any track arrives, computed once from the site file so
that the map needs no network at all. Angles leave here in radians, azimuth clockwise from
north (the site convention); the page converts to screen angles.

Coverage ranges: a radar's is its range window (``range_offset_m`` to ``range_offset_m +
samples_per_chirp`` range bins, the bin being ``c / (2 S N / fs)``); a camera has no range
of its own, so its fan is drawn to the distance at which a 0.5 m target spans
``CAMERA_MIN_TARGET_PX`` pixels (about 140 m for the demo's 60 degree 1280 px cameras).
"""

from __future__ import annotations

import math

import numpy as np

from common.config import SiteConfig
from common.sensors import rooftop_enu_m

__all__ = ["CAMERA_MIN_TARGET_PX", "camera_range_m", "radar_range_window_m", "site_plan"]

C_MPS = 299_792_458.0
CAMERA_MIN_TARGET_PX = 4.0  # a target this many pixels wide is about the detector's limit
CAMERA_TARGET_SIZE_M = 0.5


def camera_range_m(cam) -> float:
    """Distance at which a 0.5 m target spans :data:`CAMERA_MIN_TARGET_PX` pixels, metres."""
    w = cam.image_size_px[0]
    fx_px = cam.K[0][0] if cam.K is not None else (w / 2) / math.tan(math.radians(cam.hfov_deg) / 2)
    return CAMERA_TARGET_SIZE_M * fx_px / CAMERA_MIN_TARGET_PX


def camera_hfov_rad(cam) -> float:
    if cam.hfov_deg is not None:
        return math.radians(cam.hfov_deg)
    w = cam.image_size_px[0]
    return 2 * math.atan((w / 2) / cam.K[0][0])


def radar_range_window_m(radar) -> tuple[float, float]:
    """(nearest, farthest) range of the radar's range window, metres (a plot radar: its stated ranges)."""
    wf = getattr(radar, "waveform", None)
    if wf is None:
        return radar.min_range_m, radar.max_range_m
    slope_hz_per_s = wf.bandwidth_hz / wf.chirp_duration_s
    bin_m = C_MPS / (2 * slope_hz_per_s * wf.samples_per_chirp / wf.sample_rate_hz)
    return wf.range_offset_m, wf.range_offset_m + wf.samples_per_chirp * bin_m


def _zones(site: SiteConfig) -> list[dict]:
    """The site's ``[[zones]]`` as ENU polygons with their highest rule severity (WGS84 vertices converted)."""
    from common.geodesy import geodetic2enu

    order = {"info": 0, "warning": 1, "critical": 2}
    o = site.site.origin
    out = []
    for z in site.zones or []:
        if z.polygon_enu_m is not None:
            poly = [[float(p[0]), float(p[1])] for p in z.polygon_enu_m]
        else:
            poly = [[float(x) for x in geodetic2enu(lat, lon, o.alt_m, o.lat_deg, o.lon_deg, o.alt_m)[:2]]
                    for lat, lon in z.polygon_wgs84_deg]
        sev = max((r.severity for r in z.rules), key=order.get, default="info")
        out.append({"name": z.name, "polygon_enu_m": poly, "severity": sev, "floor_m": z.floor_m,
                    "ceiling_m": z.ceiling_m, "heights_above": getattr(z, "heights_above", None),
                    "approach_m": z.approach_m, "rules": [r.name for r in z.rules]})
    return out


def site_plan(site: SiteConfig) -> dict:
    """The map layers of ``site`` (JSON-ready): rooftops, cameras, radars, zones, extent."""
    roofs = []
    for r in site.rooftops:
        p = rooftop_enu_m(site, r.id)
        roofs.append({"id": r.id, "e_m": float(p[0]), "n_m": float(p[1]), "u_m": float(p[2])})
    cams = []
    for c in site.cameras:
        p = rooftop_enu_m(site, c.rooftop) + np.asarray(c.offset_m, float)
        cams.append({"id": c.id, "rooftop": c.rooftop, "e_m": float(p[0]), "n_m": float(p[1]),
                     "yaw_rad": c.yaw_rad, "hfov_rad": camera_hfov_rad(c), "range_m": camera_range_m(c)})
    rads = []
    for r in site.all_radars:
        p = rooftop_enu_m(site, r.rooftop) + np.asarray(r.offset_m, float)
        near_m, far_m = radar_range_window_m(r)
        rads.append({"id": r.id, "rooftop": r.rooftop, "e_m": float(p[0]), "n_m": float(p[1]), "yaw_rad": r.yaw_rad,
                     "beam_az_rad": math.radians(r.coverage_az_deg), "min_range_m": near_m, "max_range_m": far_m})
    zones = _zones(site)
    pts = [(x["e_m"], x["n_m"]) for x in roofs]
    for s in cams:
        pts += _fan_points(s["e_m"], s["n_m"], s["yaw_rad"], s["hfov_rad"], s["range_m"])
    for s in rads:
        pts += _fan_points(s["e_m"], s["n_m"], s["yaw_rad"], s["beam_az_rad"], s["max_range_m"])
    for z in zones:
        pts += [tuple(p) for p in z["polygon_enu_m"]]
    e = [p[0] for p in pts]
    n = [p[1] for p in pts]
    o = site.site.origin
    return {"site": site.site.name, "origin": {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m},
            "rooftops": roofs, "cameras": cams, "radars": rads, "zones": zones,
            "extent_enu_m": [min(e) - 20, min(n) - 20, max(e) + 20, max(n) + 20],
            "tiles": {"max_zoom": site.console.tile_max_zoom, "attribution": site.console.tile_attribution}
            if site.console.tile_url else None}


def _fan_points(e_m: float, n_m: float, yaw_rad: float, width_rad: float, range_m: float) -> list[tuple]:
    out = [(e_m, n_m)]
    for k in range(5):
        a = yaw_rad - width_rad / 2 + width_rad * k / 4
        out.append((e_m + range_m * math.sin(a), n_m + range_m * math.cos(a)))
    return out
