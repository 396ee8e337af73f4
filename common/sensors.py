"""Wiring: site configuration -> geometric sensor models (the one place this happens).

:func:`build_cameras` and :func:`build_radars` turn the validated config into the pure
models the simulators, agents and fusion share, so all of them use one forward model.
"""

from __future__ import annotations

import numpy as np

from common.camera_model import K_from_fov, PinholeCamera
from common.config import CameraConfig, PlotRadarConfig, RadarConfig, SiteConfig
from common.geodesy import geodetic2enu
from common.radar_model import RadarGeometry

__all__ = ["rooftop_enu_m", "build_camera", "build_cameras", "build_radar_geometry", "build_radars",
           "build_all_radars"]


def rooftop_enu_m(site: SiteConfig, rooftop_id: str) -> np.ndarray:
    """Rooftop reference point in the site ENU frame, (3,) metres."""
    roof = site.rooftop(rooftop_id)
    if roof.enu_m is not None:
        return np.asarray(roof.enu_m, float)
    o = site.site.origin
    g = roof.wgs84
    return geodetic2enu(g.lat_deg, g.lon_deg, g.alt_m, o.lat_deg, o.lon_deg, o.alt_m)


def build_camera(site: SiteConfig, cam: CameraConfig) -> PinholeCamera:
    w, h = cam.image_size_px
    if cam.K is not None:
        K = np.asarray(cam.K, float)
    else:
        K = K_from_fov(w, h, np.radians(cam.hfov_deg), np.radians(cam.vfov_deg))
    pos = rooftop_enu_m(site, cam.rooftop) + np.asarray(cam.offset_m, float)
    dist = None if cam.distortion is None else np.asarray(cam.distortion, float)
    return PinholeCamera.from_pose(K, pos, cam.yaw_rad, cam.pitch_rad, cam.roll_rad, (w, h), dist)


def build_cameras(site: SiteConfig) -> dict[str, PinholeCamera]:
    return {c.id: build_camera(site, c) for c in site.cameras}


def build_radar_geometry(site: SiteConfig, radar: RadarConfig | PlotRadarConfig) -> RadarGeometry:
    pos = rooftop_enu_m(site, radar.rooftop) + np.asarray(radar.offset_m, float)
    return RadarGeometry.from_pose(pos, radar.yaw_rad, radar.pitch_rad, radar.roll_rad)


def build_radars(site: SiteConfig) -> dict[str, RadarGeometry]:
    return {r.id: build_radar_geometry(site, r) for r in site.radars}


def build_all_radars(site: SiteConfig) -> dict[str, RadarGeometry]:
    """FMCW and plot-level radars (``site.all_radars``): the geometry fusion fuses."""
    return {r.id: build_radar_geometry(site, r) for r in site.all_radars}
