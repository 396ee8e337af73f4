"""Radar scattering model of a target: a body point plus line scatterers (blades, wings).

Each target is reduced, at every chirp time, to

* point scatterers (the body), and
* straight line scatterers (every rotor blade, hub to tip; every bird wing, shoulder to
  tip), each the continuum of points along the blade of V. C. Chen's rotating-blade model.
  The coherent sum of the points of one line is integrated analytically (the ``sinc``
  "blade flash"), which is exact for a uniform blade and free of the grating artefacts a
  handful of discrete points would add.

The geometry follows :class:`simulators.targets.TargetState`: the body frame is x right,
y forward, z up, rotated by the target's yaw into ENU and translated along its velocity
during the dwell (stop-and-hop: one position per chirp). Pure numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.rotations import R_enu_from_boresight
from simulators.targets import TargetState

__all__ = ["WING_FLAP_AMPLITUDE_RAD", "WING_RCS_FRACTION", "Scatterers", "line_echo", "target_scatterers"]

WING_FLAP_AMPLITUDE_RAD = 0.7  # +-40 degrees of flapping
WING_RCS_FRACTION = 0.6  # broadside RCS of one wing relative to the bird's body


@dataclass(frozen=True)
class Scatterers:
    """One target's scatterers at K chirp times (site ENU, metres).

    Attributes
    ----------
    body_enu_m : (K, 3) body centre per chirp.
    point_enu_m : (P, K, 3) point scatterers; ``point_rcs_m2`` (P,) their RCS.
    line_start_enu_m, line_end_enu_m : (S, K, 3) line scatterers (blade hub -> tip);
        ``line_rcs_m2`` (S,) their broadside (flash) RCS.
    """

    body_enu_m: np.ndarray
    point_enu_m: np.ndarray
    point_rcs_m2: np.ndarray
    line_start_enu_m: np.ndarray
    line_end_enu_m: np.ndarray
    line_rcs_m2: np.ndarray


def _perp_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = axis / np.linalg.norm(axis)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def target_scatterers(state: TargetState, t_s: np.ndarray) -> Scatterers:
    """Scatterers of ``state`` at absolute times ``t_s`` (K,) seconds (same clock as ``state.t_s``)."""
    t = np.asarray(t_s, float)
    dt = t - state.t_s
    body = np.asarray(state.p_enu_m, float)[None, :] + dt[:, None] * np.asarray(state.v_enu_mps, float)[None, :]
    R = R_enu_from_boresight(state.yaw_rad, 0.0, 0.0)  # body (right, forward, up) -> ENU
    p = state.params
    starts, ends, rcs = [], [], []
    if p.rotors:
        L_max = max(r.blade_length_m for r in p.rotors)
        for rotor in p.rotors:
            axis = np.asarray(rotor.axis_body, float)
            e1, e2 = _perp_basis(axis)
            hub_enu = body + (R @ np.asarray(rotor.hub_body_m, float))[None, :]
            # blade flash RCS scales with the square of the blade length
            blade_rcs = p.blade_rcs_m2 * (rotor.blade_length_m / L_max) ** 2
            for b in range(rotor.blades):
                theta = rotor.phase_rad + 2 * np.pi * rotor.rate_hz * t + 2 * np.pi * b / rotor.blades
                d_body = np.cos(theta)[:, None] * e1[None, :] + np.sin(theta)[:, None] * e2[None, :]
                tip = hub_enu + rotor.blade_length_m * (d_body @ R.T)
                starts.append(hub_enu)
                ends.append(tip)
                rcs.append(blade_rcs)
    if p.wing_span_m > 0 and p.flap_rate_hz > 0:
        psi = WING_FLAP_AMPLITUDE_RAD * np.sin(2 * np.pi * p.flap_rate_hz * t + state.target_id)
        half = 0.5 * p.wing_span_m
        for side in (-1.0, 1.0):
            shoulder = body + (R @ np.array([side * 0.08 * half, 0.0, 0.0]))[None, :]
            d_body = np.stack([side * np.cos(psi), np.zeros_like(psi), np.sin(psi)], axis=1)
            starts.append(shoulder)
            ends.append(shoulder + 0.92 * half * (d_body @ R.T))
            rcs.append(WING_RCS_FRACTION * p.body_rcs_m2)
    K = t.shape[0]
    if starts:
        ls, le, lr = np.stack(starts), np.stack(ends), np.asarray(rcs, float)
    else:
        ls = le = np.zeros((0, K, 3))
        lr = np.zeros(0)
    return Scatterers(body, body[None], np.array([p.body_rcs_m2]), ls, le, lr)


def line_echo(start_enu_m: np.ndarray, end_enu_m: np.ndarray, radar_enu_m: np.ndarray,
              wavelength_m: float) -> np.ndarray:
    """Normalised two-way echo of uniform line scatterers, (S, K) complex.

    The integral over the line of ``exp(-j 4 pi R(s) / lambda)`` for s in [0, 1] with
    R(s) = R_start + s D (far field, D the line's extent along the line of sight):
    ``exp(-j 4 pi R_start / lambda) exp(-j 2 pi D / lambda) sinc(2 D / lambda)``.
    Its magnitude is 1 at broadside (the blade flash) and falls as the blade turns.
    """
    rel = start_enu_m - radar_enu_m
    r_start = np.linalg.norm(rel, axis=-1)
    u = rel / r_start[..., None]
    D = np.einsum("skc,skc->sk", end_enu_m - start_enu_m, u)
    k = 2 * np.pi / wavelength_m
    return np.exp(-1j * (2 * k * r_start + k * D)) * np.sinc(2 * D / wavelength_m)
