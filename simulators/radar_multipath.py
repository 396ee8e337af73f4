"""Rooftop multipath for the radar simulator: echoes that bounce off the roof under the radar.

A radar on a roof sees a target over a flat reflecting surface (the roof, a plane
``z = surface_z_enu_m`` in the site frame) with amplitude reflection coefficient
``rho e^{j phase}``. By the image method each scatterer has a mirror image below the
surface, and the received echo is the sum of four paths (transmit leg, receive leg):

* direct / direct: the ordinary echo (:mod:`simulators.radar_echo`);
* direct / bounce and bounce / direct: two paths of the same length ``R + R'`` (R to the
  scatterer, R' to its image), amplitude ``rho`` each, arriving from the image's direction
  and from the target's direction respectively;
* bounce / bounce: length ``2 R'``, amplitude ``rho^2``, from the image's direction.

The bounce paths carry the target's own micro-Doppler (the image moves with it), fall in
the same or the next range bin (``R' - R ~ 2 h sin(el)`` for a radar h above the roof) and
fade against the direct echo with the target's height: the interference a rooftop radar's
range, angle and micro-Doppler estimates must live with. Line scatterers (blades, wings)
are integrated analytically over both legs as in
:func:`simulators.radar_scatterers.line_echo`. Pure numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulators.radar_scatterers import Scatterers

__all__ = ["Multipath", "bounce_paths", "mirror_scatterers"]


@dataclass(frozen=True)
class Multipath:
    """A flat reflecting surface under the radar.

    Attributes
    ----------
    surface_z_enu_m : height of the surface (the roof) in the site frame, metres.
    rho : amplitude reflection coefficient magnitude, [0, 1] (rough roofs 0.1-0.5).
    phase_rad : reflection phase (pi: a conducting surface at grazing incidence).
    """

    surface_z_enu_m: float
    rho: float = 0.3
    phase_rad: float = np.pi


def mirror_scatterers(sc: Scatterers, surface_z_enu_m: float) -> Scatterers:
    """The image of every scatterer below the plane ``z = surface_z_enu_m`` (same RCS)."""

    def m(p: np.ndarray) -> np.ndarray:
        q = np.array(p, float, copy=True)
        if q.size:
            q[..., 2] = 2.0 * surface_z_enu_m - q[..., 2]
        return q

    return Scatterers(m(sc.body_enu_m), m(sc.point_enu_m), sc.point_rcs_m2, m(sc.line_start_enu_m),
                      m(sc.line_end_enu_m), sc.line_rcs_m2)


def _path_echo(a: Scatterers, b: Scatterers, radar_enu_m: np.ndarray, wavelength_m: float) -> np.ndarray:
    """(K,) normalised echo over the path radar -> a -> (surface) -> radar seen via b.

    The one-way lengths to the scatterers of ``a`` and ``b`` add: a point contributes
    ``exp(-j k (R_a + R_b))``; a line, with R(s) = R_start + s D along it on both legs,
    ``exp(-j k (R_a + R_b)) exp(-j k (D_a + D_b) / 2) sinc((D_a + D_b) / lambda)``
    (which is :func:`~simulators.radar_scatterers.line_echo` when ``a`` is ``b``).
    """
    k = 2 * np.pi / wavelength_m
    ra = np.linalg.norm(a.point_enu_m - radar_enu_m, axis=-1)
    rb = np.linalg.norm(b.point_enu_m - radar_enu_m, axis=-1)
    s = (np.sqrt(a.point_rcs_m2)[:, None] * np.exp(-1j * k * (ra + rb))).sum(axis=0)
    if a.line_rcs_m2.size:
        def leg(start, end):
            rel = start - radar_enu_m
            r0 = np.linalg.norm(rel, axis=-1)
            return r0, np.einsum("skc,skc->sk", end - start, rel / r0[..., None])

        r_a, d_a = leg(a.line_start_enu_m, a.line_end_enu_m)
        r_b, d_b = leg(b.line_start_enu_m, b.line_end_enu_m)
        le = np.exp(-1j * k * (r_a + r_b + 0.5 * (d_a + d_b))) * np.sinc((d_a + d_b) / wavelength_m)
        s = s + (np.sqrt(a.line_rcs_m2)[:, None] * le).sum(axis=0)
    return s


def bounce_paths(sc: Scatterers, mp: Multipath, radar_enu_m: np.ndarray, wavelength_m: float
                 ) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray, bool, int, complex]]]:
    """The image's body track (K, 3) and the three bounce paths of one target:
    [(echo (K,), effective range (K,) m, arrives from the image, legs via the image, weight)].

    Echoes are normalised like the direct one (unit RCS amplitude); the effective
    (two-way / 2) range sets the beat tone; the arrival direction sets the receive-channel
    phases; the legs via the image set the beam gain (one leg each way: the direct
    path's gain on one, the image direction's on the other); the weight is
    ``rho e^{j phase}`` per bounce.
    """
    img = mirror_scatterers(sc, mp.surface_z_enu_m)
    r_d = np.linalg.norm(sc.body_enu_m - radar_enu_m, axis=1)
    r_i = np.linalg.norm(img.body_enu_m - radar_enu_m, axis=1)
    g = complex(mp.rho * np.exp(1j * mp.phase_rad))
    mixed = _path_echo(sc, img, radar_enu_m, wavelength_m)
    double = _path_echo(img, img, radar_enu_m, wavelength_m)
    r_mixed = 0.5 * (r_d + r_i)
    return img.body_enu_m, [(mixed, r_mixed, True, 1, g), (mixed, r_mixed, False, 1, g),
                            (double, r_i, True, 2, g * g)]
