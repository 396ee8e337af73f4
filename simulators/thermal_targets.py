"""Targets by their heat: the visible renderer's shapes with temperatures, plus hot spots and exhaust.

:func:`thermal_parts` returns one target's parts in its body frame (x right, y forward, z up,
metres), each with the band radiance it emits and its coverage ``alpha``. The airframe is
the visible renderer's own geometry (:func:`simulators.camera_render._parts`: fuselage,
arms, tail boom, wings, blades swept over the exposure), so a thermal and a visible camera
see one shape; this module gives it temperatures and adds what only heat shows, plus a
quadrotor's landing legs and gimbal (the visible shape lacks them; in thermal they make the
blob as tall as real drones', 1.5-1.7x wider than tall in the real ir videos, not 2.4-2.9x):

* quadrotor: a warm shell and arms (flight controller, ESCs, sun), four hot motors at the
  rotor hubs (``MOTOR_RISE_K``), the battery under the body, legs, skids and a gimbal;
  blades near the air temperature;
* helicopter: fuselage, tail boom, a warm gearbox mast, a hot engine behind the mast and its
  exhaust plume (hot gas, partly transparent: ``alpha`` is the gas emissivity) trailing aft;
* bird: a warm body and head (feathers insulate a ~40 C core) and cooler wings;
* airplane: skin at the air temperature of its altitude (lapse rate), two hot engine
  nacelles under the wings, each with an exhaust plume.

Temperatures are rises over the air at the target's height (:class:`ThermalConditions`);
sunlit shells gain ``SOLAR_RISE_K`` x daylight. A solid part's radiance is
``eps L(T) + (1 - eps) L_env`` (``L_env``: what its surface reflects, W m^-2 sr^-1).
"""

from __future__ import annotations

import numpy as np

from simulators.camera_render import _ellipsoid, _parts, _segment
from simulators.targets import TargetState
from simulators.thermal_physics import ThermalConditions, band_radiance_w_m2sr

__all__ = ["BOLOMETER_TIME_S", "MOTOR_RISE_K", "SOLAR_RISE_K", "thermal_parts"]

BOLOMETER_TIME_S = 0.010  # microbolometer thermal time constant: the "exposure" that smears rotors
MOTOR_RISE_K = 35.0
BATTERY_RISE_K = 12.0
ENGINE_RISE_K = 60.0
JET_RISE_K = 70.0
GIMBAL_RISE_K = 8.0
SHELL_RISE_K = 8.0  # a quadrotor's shell over the flight controller, ESCs and battery
ARM_RISE_K = 4.0
GEAR_HEIGHT = 0.8  # landing legs, x blade length
BIRD_BODY_RISE_K = 12.0
SOLAR_RISE_K = 5.0
EPS_SOLID = 0.92


def _gear_and_gimbal(p, l_gear: float, l_gimbal: float) -> list:
    """A quadrotor's landing legs, skids and camera gimbal under the body (radiances given).

    Proportions of a camera drone (a Phantom-class airframe stands about 0.55x its motor
    diagonal tall): legs ``GEAR_HEIGHT`` x blade length below the body.
    """
    L = p.rotors[0].blade_length_m
    bl, bh = p.body_length_m, p.body_height_m
    z_top, z_foot = -0.4 * bh, -0.4 * bh - GEAR_HEIGHT * L
    rod = 0.05 * L
    out = [(_ellipsoid((0, 0.2 * bl, -0.5 * bh - 0.22 * L), (0.2 * L, 0.2 * L, 0.2 * L)), l_gimbal, 1.0, True)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            out.append((_segment((sx * 0.25 * bl, sy * 0.25 * bl, z_top), (sx * 0.42 * bl, sy * 0.3 * bl, z_foot), rod),
                        l_gear, 1.0, True))
        out.append((_segment((sx * 0.42 * bl, -0.45 * bl, z_foot), (sx * 0.42 * bl, 0.45 * bl, z_foot), rod),
                    l_gear, 1.0, True))
    return out


def _plume(start, axis, length_m: float, radius_m: float, rise_k: float, eps: float) -> list:
    """Exhaust as three blobs along ``axis`` from ``start``: (points, rise K, emissivity) each, cooling and thinning."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    out = []
    for k, (f, grow, heat, e) in enumerate(((0.2, 1.0, 1.0, 1.0), (0.5, 1.6, 0.6, 0.6), (0.85, 2.3, 0.3, 0.3))):
        c = np.asarray(start, float) + a * f * length_m
        semi = radius_m * grow * np.array([1.0, 1.0, 1.0]) + np.abs(a) * 0.18 * length_m
        out.append((_ellipsoid(c, semi), rise_k * heat, eps * e))
    return out


def thermal_parts(state: TargetState, t_s: float, cond: ThermalConditions, l_env: float) -> list:
    """Body-frame parts of one target: list of (points (M, 3) m, radiance W m^-2 sr^-1, alpha, hull).

    Drawn in list order (later parts over earlier ones). ``hull`` False marks a blade
    sector (drawn as its polygon, not its convex hull), as in the visible renderer.

    Parameters
    ----------
    state : the target at ``t_s`` (its height sets the air temperature around it).
    t_s : capture time, seconds (rotor phase, wing flap).
    cond : thermal conditions of the scene.
    l_env : radiance the surfaces reflect (the mean of sky and ground), W m^-2 sr^-1.
    """
    p = state.params
    air_k = float(cond.air_k_at(state.p_enu_m[2]))
    sun = SOLAR_RISE_K * cond.daylight

    def solid(rise_k: float, eps: float = EPS_SOLID) -> float:
        return float(eps * band_radiance_w_m2sr(air_k + rise_k) + (1.0 - eps) * l_env)

    def gas(rise_k: float) -> float:
        return float(band_radiance_w_m2sr(air_k + rise_k))

    shape = _parts(state, t_s, BOLOMETER_TIME_S)
    frame = [s for s in shape if len(s) < 4]
    blades = [(s[0], solid(0.0), s[2], False) for s in shape if len(s) >= 4]
    out = []
    if p.cls == "quadrotor":
        out.append((frame[0][0], solid(SHELL_RISE_K + sun), 1.0, True))
        out += [(f[0], solid(ARM_RISE_K + 0.8 * sun), 1.0, True) for f in frame[1:]]
        bl, bh = p.body_length_m, p.body_height_m
        out.append((_ellipsoid((0, 0, -0.45 * bh), (0.3 * bl, 0.42 * bl, 0.3 * bh)), solid(BATTERY_RISE_K), 1.0, True))
        out += _gear_and_gimbal(p, solid(1.0 + 0.8 * sun), solid(GIMBAL_RISE_K + sun))
        for r in p.rotors:
            m = 0.14 * r.blade_length_m
            out.append((_ellipsoid(r.hub_body_m, (m, m, 0.8 * m)), solid(MOTOR_RISE_K, 0.85), 1.0, True))
        return out + blades
    if p.cls == "helicopter":
        bl, bh = p.body_length_m, p.body_height_m
        out.append((frame[0][0], solid(4.0 + sun), 1.0, True))
        out.append((frame[1][0], solid(1.0 + 0.8 * sun), 1.0, True))
        out.append((frame[2][0], solid(10.0), 1.0, True))  # mast and gearbox
        out += blades
        out.append((_ellipsoid((0, -0.12 * bl, 0.35 * bh), (0.1 * bl, 0.16 * bl, 0.25 * bh)),
                    solid(ENGINE_RISE_K), 1.0, True))
        out += [(pts, gas(rise), eps, True) for pts, rise, eps in
                _plume((0, -0.28 * bl, 0.3 * bh), (0, -1.0, -0.35), 0.6 * bl, 0.05 * bl, 150.0, 0.2)]
        return out
    if p.cls == "bird":
        out.append((frame[0][0], solid(BIRD_BODY_RISE_K, 0.95), 1.0, True))
        out.append((frame[1][0], solid(BIRD_BODY_RISE_K + 3.0, 0.95), 1.0, True))
        out += [(f[0], solid(3.0 + 0.4 * sun, 0.95), 1.0, True) for f in frame[2:]]
        return out
    if p.cls == "airplane":
        L, span = p.body_length_m, p.wing_span_m
        out.append((frame[0][0], solid(4.0 + sun), 1.0, True))  # the cabin is heated
        out += [(f[0], solid(1.0 + sun), 1.0, True) for f in frame[1:]]
        for side in (-1, 1):
            nacelle = (side * 0.28 * span, 0.0, -0.04 * L)
            out.append((_ellipsoid(nacelle, (0.03 * span, 0.07 * L, 0.03 * span)), solid(JET_RISE_K), 1.0, True))
            out += [(pts, gas(rise), eps, True) for pts, rise, eps in
                    _plume((nacelle[0], -0.07 * L, nacelle[2]), (0, -1.0, 0.0), 0.5 * L, 0.025 * span, 200.0, 0.25)]
        return out
    raise ValueError(f"no thermal model for target class {p.cls!r}")
