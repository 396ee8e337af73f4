"""Where an alert is, in the coordinates people use: WGS84 and range/bearing from a named point.

:class:`AlertWhere` is built once from the site: the origin (WGS84) for pymap3d's
``enu2geodetic``, and each zone's reference point (``reference`` in ``[[zones]]``: the zone's
polygon centroid, named after the zone; the site origin, ``origin``; or a rooftop, by its
id), in site ENU metres. :meth:`AlertWhere.fields` gives the alert's ``lat_deg``,
``lon_deg``, ``alt_m`` (above the WGS84 ellipsoid) and ``ref_name``, ``ref_range_m``
(horizontal), ``ref_bearing_deg`` (clockwise from true north, [0, 360)) for an ENU
position; the reference is the zone's for a zone event or a track inside a zone, else the
site origin.

WGS84 comes from pymap3d: within ``LOCAL_RADIUS_M`` of the origin through its second-order
expansion (value, Jacobian and Hessian of pymap3d's ``enu2geodetic`` at the origin, taken by
central differences of pymap3d itself once at start; within 5 km it agrees with pymap3d to
3 mm horizontally and 1 mm in height: ``tests/unit/test_fusion_zones.py`` checks it), since one scalar
``enu2geodetic`` call costs ~60 us (iterative ECEF -> geodetic) and an alert needs one;
beyond that radius pymap3d is called directly.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d

from common.config import SiteConfig
from common.geodesy import geodetic2enu

__all__ = ["LOCAL_RADIUS_M", "AlertWhere"]

LOCAL_RADIUS_M = 5000.0
_STEP_M = 50.0  # finite-difference step of the expansion


class AlertWhere:
    """Site origin and reference points; ``fields(p_enu_m, zone)`` -> the alert's where-fields."""

    def __init__(self, site: SiteConfig):
        o = site.site.origin
        self.origin = (o.lat_deg, o.lon_deg, o.alt_m)
        self._ell = pymap3d.Ellipsoid.from_name("wgs84")  # built once: pymap3d makes one per call otherwise
        self._f0, self._jac, self._hess = self._expansion()
        self._hess9 = 0.5 * self._hess.reshape(3, 9).T        # (9, 3): 0.5 p' H_k p as one product
        # the same expansion as Python floats, for the few positions of one window's alerts (numpy's
        # per-call cost is most of the arithmetic on one 3-vector)
        # per output: value, Jacobian row (e, n, u), then the Hessian half-terms of ee, en, eu, nn, nu, uu
        h = [self._hess9[:, k].tolist() for k in range(3)]
        self._rows = [(float(self._f0[k]), *self._jac[k].tolist(), h[k][0], h[k][1] + h[k][3], h[k][2] + h[k][6],
                       h[k][4], h[k][5] + h[k][7], h[k][8]) for k in range(3)]
        roofs = {}
        for r in site.rooftops:
            roofs[r.id] = (np.asarray(r.enu_m, float) if r.enu_m is not None else
                           geodetic2enu(r.wgs84.lat_deg, r.wgs84.lon_deg, r.wgs84.alt_m, *self.origin))[:2]
        self.refs: dict[str, tuple[str, tuple[float, float]]] = {}  # zone -> (name, ENU east, north m)
        if site.zones:
            from services.fusion.zones import compile_zones

            cent = compile_zones(site).centroid_enu_m
            for i, z in enumerate(site.zones):
                if z.reference == "centroid":
                    self.refs[z.name] = (z.name, tuple(cent[i].tolist()))
                elif z.reference == "origin":
                    self.refs[z.name] = ("origin", (0.0, 0.0))
                else:
                    self.refs[z.name] = (z.reference, tuple(roofs[z.reference].tolist()))

    def _exact(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) ENU metres -> (N, 3) lat_deg, lon_deg, alt_m through pymap3d."""
        lat, lon, alt = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], *self.origin, ell=self._ell)
        return np.stack([np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)], -1).reshape(-1, 3)

    def _expansion(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """pymap3d's enu2geodetic at the origin: value (3,), Jacobian (3, 3), Hessian (3, 3, 3), by central differences."""
        h, e = _STEP_M, np.eye(3)
        f0 = self._exact(np.zeros((1, 3)))[0]
        jac = np.stack([(self._exact(h * e[i][None])[0] - self._exact(-h * e[i][None])[0]) / (2 * h)
                        for i in range(3)], -1)
        hess = np.zeros((3, 3, 3))
        for i in range(3):
            for j in range(3):
                pp, pm, mp, mm = (self._exact((si * h * e[i] + sj * h * e[j])[None])[0]
                                  for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)))
                hess[:, i, j] = (pp - pm - mp + mm) / (4 * h * h)
        return f0, jac, hess

    def geodetic(self, p_enu_m) -> np.ndarray:
        """(N, 3) ENU metres -> (N, 3) WGS84 (lat_deg, lon_deg, alt_m above the ellipsoid)."""
        p = np.asarray(p_enu_m, float).reshape(-1, 3)
        pp = (p[:, :, None] * p[:, None, :]).reshape(-1, 9)   # p_i p_j, for the Hessian term
        out = self._f0 + p @ self._jac.T + pp @ self._hess9
        far = pp[:, 0] + pp[:, 4] + pp[:, 8] > LOCAL_RADIUS_M ** 2
        if far.any():
            out[far] = self._exact(p[far])
        return out

    def fields(self, p_enu_m, zone: str | None = None, lla: tuple[float, float, float] | None = None) -> dict:
        """Where-fields for one position (ENU metres, a list of floats or an array; None: a bearing-only
        track, every field null); ``lla``: its :meth:`geodetic_one`, if the caller has it."""
        if p_enu_m is None:
            return {}
        return self._one(p_enu_m if type(p_enu_m) is list else np.asarray(p_enu_m, float).ravel().tolist(), zone, lla)

    def geodetic_one(self, p_enu_m: list[float]) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of one ENU position (a list of three floats), unrounded."""
        return self._geodetic_one(*p_enu_m)

    def _geodetic_one(self, e: float, n: float, u: float) -> tuple[float, float, float]:
        """:meth:`geodetic` of one ENU position in Python floats (pymap3d beyond ``LOCAL_RADIUS_M``)."""
        ee, nn, uu, en, eu, nu = e * e, n * n, u * u, e * n, e * u, n * u
        if ee + nn + uu > LOCAL_RADIUS_M ** 2:
            lat, lon, alt = self._exact(np.array([[e, n, u]]))[0].tolist()
            return lat, lon, alt
        (f0, a0, b0, c0, p0, q0, r0, s0, t0, w0), (f1, a1, b1, c1, p1, q1, r1, s1, t1, w1), \
            (f2, a2, b2, c2, p2, q2, r2, s2, t2, w2) = self._rows
        return (f0 + a0 * e + b0 * n + c0 * u + p0 * ee + q0 * en + r0 * eu + s0 * nn + t0 * nu + w0 * uu,
                f1 + a1 * e + b1 * n + c1 * u + p1 * ee + q1 * en + r1 * eu + s1 * nn + t1 * nu + w1 * uu,
                f2 + a2 * e + b2 * n + c2 * u + p2 * ee + q2 * en + r2 * eu + s2 * nn + t2 * nu + w2 * uu)

    def _one(self, p: list[float], zone: str | None, lla: tuple[float, float, float] | None = None) -> dict:
        lat, lon, alt = self._geodetic_one(*p) if lla is None else lla
        name, ref = self.refs.get(zone, ("origin", (0.0, 0.0))) if zone else ("origin", (0.0, 0.0))
        de, dn = p[0] - ref[0], p[1] - ref[1]
        bearing = math.degrees(math.atan2(de, dn)) % 360.0
        return {"lat_deg": round(lat, 7), "lon_deg": round(lon, 7), "alt_m": round(alt, 2), "ref_name": name,
                "ref_range_m": round(math.hypot(de, dn), 2), "ref_bearing_deg": round(bearing, 2) % 360.0}
