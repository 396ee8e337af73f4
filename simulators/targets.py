"""Target physics shared by every simulator: what a target is and where it is at time t.

A :class:`TargetParams` holds the physical parameters of one target (drawn once per
target from the class ranges in :func:`draw_params`); a :class:`TargetState` is the
target at one instant, which is all a renderer or an echo synthesiser needs. Both
simulators read the same state, so camera and radar see one ground truth.

Class physics (the issue's ranges; blade-tip speed kept at or below ``MAX_TIP_SPEED_MPS``
by drawing the rotation rate within what the drawn blade length allows):

* helicopter: one main rotor, 2-3 blades, blade 0.25-0.6 m, 20-40 rev/s, plus a tail
  rotor in a vertical plane (2 blades, ~1/6 the length, ~5x the rate);
* quadrotor: 4 rotors, 2 blades, blade 0.08-0.15 m, 70-150 rev/s, rotors not
  synchronised (each its own rate within +-8 % and its own phase);
* bird: flapping wings at 2-12 Hz, span 0.3-1.2 m, no rotating parts;
* airplane: a fixed-wing aircraft, wing span 10-36 m (a light single to a narrow-body
  airliner; length 0.85-1.05 x span), flying at ``AIRPLANE_SPEED_MPS`` (60-250 m/s) at
  ``AIRPLANE_ALTITUDE_M`` (300-3000 m) above the site; to the radar a rigid body (no
  rotors or flapping wings, so no micro-Doppler: propellers and engine blades are not
  modelled), with a body RCS of about 2-25 m^2 growing with the span squared.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["AIRPLANE_ALTITUDE_M", "AIRPLANE_SPEED_MPS", "MAX_TIP_SPEED_MPS", "Rotor", "TargetParams", "TargetState",
           "draw_params"]

MAX_TIP_SPEED_MPS = 150.0
AIRPLANE_SPEED_MPS = (60.0, 250.0)  # approach to cruise, m/s
AIRPLANE_ALTITUDE_M = (300.0, 3000.0)  # above the site, metres


@dataclass(frozen=True)
class Rotor:
    """One rotor in the target's body frame (x right, y forward, z up), metres.

    ``axis_body`` is the spin axis (z for a horizontal rotor, x for a tail rotor).
    """

    hub_body_m: tuple[float, float, float]
    axis_body: tuple[float, float, float]
    blades: int
    blade_length_m: float
    rate_hz: float  # revolutions per second
    phase_rad: float = 0.0

    @property
    def tip_speed_mps(self) -> float:
        return 2.0 * np.pi * self.rate_hz * self.blade_length_m


@dataclass(frozen=True)
class TargetParams:
    """Physical description of one target.

    Attributes
    ----------
    cls : "helicopter", "quadrotor", "bird" or "airplane".
    size_m : overall span (rotor tip to tip, or wing span), metres.
    body_length_m, body_height_m : fuselage (or bird body) extents, metres.
    rotors : rotors (empty for birds and airplanes).
    wing_span_m : birds and airplanes (0 otherwise); flap_rate_hz : birds only (0 otherwise).
    body_rcs_m2, blade_rcs_m2 : radar cross-sections of the body and of one blade (composite
        blades reflect weakly), square metres.
    colour_bgr : body colour for the camera renderer.
    """

    cls: str
    size_m: float
    body_length_m: float
    body_height_m: float
    rotors: tuple[Rotor, ...] = ()
    wing_span_m: float = 0.0
    flap_rate_hz: float = 0.0
    body_rcs_m2: float = 0.01
    blade_rcs_m2: float = 0.001
    colour_bgr: tuple[int, int, int] = (40, 40, 40)


@dataclass(frozen=True)
class TargetState:
    """One target at one instant (site ENU frame)."""

    target_id: int
    params: TargetParams
    t_s: float
    p_enu_m: np.ndarray
    v_enu_mps: np.ndarray
    yaw_rad: float = 0.0  # heading of the body's forward axis, clockwise from north
    extra: dict = field(default_factory=dict)

    @property
    def cls(self) -> str:
        return self.params.cls


def _rate_for(length_m: float, lo_hz: float, hi_hz: float, rng: np.random.Generator) -> float:
    hi = min(hi_hz, MAX_TIP_SPEED_MPS / (2 * np.pi * length_m))
    return float(rng.uniform(lo_hz, max(lo_hz, hi)))


def draw_params(cls: str, rng: np.random.Generator, **fixed) -> TargetParams:
    """Draw a target of class ``cls`` from the class physics ranges.

    Keyword arguments override drawn values: ``blades``, ``blade_length_m``,
    ``rate_hz``, ``wing_span_m``, ``flap_rate_hz``. (A class's draws never depend on the
    other classes: adding one leaves every existing target's parameters as they were.)
    """
    if cls == "helicopter":
        L = float(fixed.get("blade_length_m", rng.uniform(0.25, 0.6)))
        n = int(fixed.get("blades", rng.integers(2, 4)))
        rate = float(fixed.get("rate_hz", _rate_for(L, 20.0, 40.0, rng)))
        tail_L = L / 6.0
        tail_rate = min(5.0 * rate, 0.95 * MAX_TIP_SPEED_MPS / (2 * np.pi * tail_L))
        body = 1.4 * L
        rotors = (
            Rotor((0.0, 0.0, 0.25 * L), (0.0, 0.0, 1.0), n, L, rate, float(rng.uniform(0, 2 * np.pi))),
            Rotor((0.08 * L, -1.25 * L, 0.1 * L), (1.0, 0.0, 0.0), 2, tail_L, tail_rate,
                  float(rng.uniform(0, 2 * np.pi))),
        )
        return TargetParams("helicopter", 2 * L, body, 0.35 * L, rotors, body_rcs_m2=0.02 * (L / 0.4) ** 2,
                            blade_rcs_m2=0.004 * (L / 0.4) ** 2,
                            colour_bgr=tuple(int(c) for c in rng.integers(20, 120, 3)))
    if cls == "quadrotor":
        L = float(fixed.get("blade_length_m", rng.uniform(0.08, 0.15)))
        base = float(fixed.get("rate_hz", _rate_for(L, 70.0, 150.0, rng)))
        arm = 1.6 * L
        rotors = []
        for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
            rate = base * float(rng.uniform(0.92, 1.08))
            rate = min(rate, MAX_TIP_SPEED_MPS / (2 * np.pi * L))
            rotors.append(Rotor((sx * arm / np.sqrt(2), sy * arm / np.sqrt(2), 0.03), (0.0, 0.0, 1.0),
                                int(fixed.get("blades", 2)), L, rate, float(rng.uniform(0, 2 * np.pi))))
        size = 2 * arm / np.sqrt(2) + 2 * L
        return TargetParams("quadrotor", size, 0.8 * arm, 0.3 * arm, tuple(rotors),
                            body_rcs_m2=0.01 * (L / 0.12) ** 2, blade_rcs_m2=0.0008 * (L / 0.12) ** 2,
                            colour_bgr=tuple(int(c) for c in rng.integers(10, 200, 3)))
    if cls == "bird":
        span = float(fixed.get("wing_span_m", rng.uniform(0.3, 1.2)))
        # larger birds flap slower (roughly rate ~ span^-1)
        default_rate = float(np.clip(3.6 / span * rng.uniform(0.8, 1.25), 2.0, 12.0))
        flap = float(fixed.get("flap_rate_hz", default_rate))
        return TargetParams("bird", span, 0.35 * span, 0.12 * span, (), wing_span_m=span, flap_rate_hz=flap,
                            body_rcs_m2=0.003 * (span / 0.6) ** 2, blade_rcs_m2=0.0,
                            colour_bgr=tuple(int(c) for c in rng.integers(30, 90, 3)))
    if cls == "airplane":
        span = float(fixed.get("wing_span_m", rng.uniform(10.0, 36.0)))
        length = span * float(rng.uniform(0.85, 1.05))
        return TargetParams("airplane", span, length, 0.11 * length, (), wing_span_m=span, flap_rate_hz=0.0,
                            body_rcs_m2=2.0 * (span / 10.0) ** 2, blade_rcs_m2=0.0,
                            colour_bgr=tuple(int(c) for c in np.clip(rng.integers(150, 235) + rng.integers(-10, 11, 3),
                                                                      0, 255)))  # white to grey, faintly tinted
    raise ValueError(f"unknown target class {cls!r}")
