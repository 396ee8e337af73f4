"""Where an alert is, in the coordinates people use: WGS84 and range/bearing from a named point.

:class:`AlertWhere` is built once from the site: the origin (WGS84) for pymap3d's
``enu2geodetic``, and each zone's reference point (``reference`` in ``[[zones]]``: the zone's
polygon centroid, named after the zone; the site origin, ``origin``; or a rooftop, by its
id), in site ENU metres. :meth:`AlertWhere.fields` gives the alert's ``lat_deg``,
``lon_deg``, ``alt_m`` (above the WGS84 ellipsoid) and ``ref_name``, ``ref_range_m``
(horizontal), ``ref_bearing_deg`` (clockwise from true north, [0, 360)) for an ENU
position; the reference is the zone's for a zone event or a track inside a zone, else the
site origin.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d

from common.config import SiteConfig
from common.geodesy import geodetic2enu

__all__ = ["AlertWhere"]


class AlertWhere:
    """Site origin and reference points; ``fields(p_enu_m, zone)`` -> the alert's where-fields."""

    def __init__(self, site: SiteConfig):
        o = site.site.origin
        self.origin = (o.lat_deg, o.lon_deg, o.alt_m)
        self._ell = pymap3d.Ellipsoid.from_name("wgs84")  # built once: pymap3d makes one per call otherwise
        roofs = {}
        for r in site.rooftops:
            roofs[r.id] = (np.asarray(r.enu_m, float) if r.enu_m is not None else
                           geodetic2enu(r.wgs84.lat_deg, r.wgs84.lon_deg, r.wgs84.alt_m, *self.origin))[:2]
        self.refs: dict[str, tuple[str, np.ndarray]] = {}
        if site.zones:
            from services.fusion.zones import compile_zones

            cent = compile_zones(site).centroid_enu_m
            for i, z in enumerate(site.zones):
                if z.reference == "centroid":
                    self.refs[z.name] = (z.name, cent[i])
                elif z.reference == "origin":
                    self.refs[z.name] = ("origin", np.zeros(2))
                else:
                    self.refs[z.name] = (z.reference, roofs[z.reference])

    def fields(self, p_enu_m, zone: str | None = None) -> dict:
        """Where-fields for one position (None: a bearing-only track, every field null)."""
        return {} if p_enu_m is None else self.fields_many([p_enu_m], [zone])[0]

    def fields_many(self, p_enu_m: list, zones: list) -> list[dict]:
        """:meth:`fields` for N positions (ENU metres, each a 3-vector) in one pymap3d call."""
        if not p_enu_m:
            return []
        p = np.asarray(p_enu_m, float).reshape(-1, 3)
        lat, lon, alt = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], *self.origin, ell=self._ell)  # one call
        geo = np.stack([np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)], -1).reshape(-1, 3)
        return [self._one(p[i], geo[i], z) for i, z in enumerate(zones)]

    def _one(self, p: np.ndarray, geo: np.ndarray, zone: str | None) -> dict:
        lat, lon, alt = (float(x) for x in geo)
        name, ref = self.refs.get(zone, ("origin", np.zeros(2))) if zone else ("origin", np.zeros(2))
        de, dn = float(p[0] - ref[0]), float(p[1] - ref[1])
        bearing = math.degrees(math.atan2(de, dn)) % 360.0
        return {"lat_deg": round(lat, 7), "lon_deg": round(lon, 7), "alt_m": round(alt, 2), "ref_name": name,
                "ref_range_m": round(math.hypot(de, dn), 2), "ref_bearing_deg": round(bearing, 2) % 360.0}
