"""Target trajectories: where a target is, and how fast it moves, at scenario time t.

Every trajectory is a pure, deterministic function of time (random manoeuvres draw their
legs once, at construction, from the generator they are given). All positions are in the
site ENU frame (x east, y north, z up), metres; velocities in metres per second; times in
seconds from the scenario start. Headings are clockwise from north, radians.

Kinds (the ``type`` of a scenario's ``trajectory`` table):

* :class:`Waypoints` -- straight legs between waypoints at a speed per leg, optionally looping;
  holds (hovers) at the last waypoint once it is reached.
* :class:`Hover` -- holds a point with a slow, small sway (a real hover is never still).
* :class:`Circle` -- constant-speed circle about a centre at a fixed height.
* :class:`StraightPass` -- constant velocity from a start point along a heading (and climb).
* :func:`random_manoeuvres` -- a :class:`Waypoints` through random points in a box, with random
  leg speeds, drawn from a seeded generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Circle",
    "Hover",
    "StraightPass",
    "Trajectory",
    "Waypoints",
    "heading_rad",
    "random_manoeuvres",
]


def heading_rad(v_enu_mps: np.ndarray, default_rad: float = 0.0) -> float:
    """Heading of a velocity, clockwise from north, radians; ``default_rad`` when (nearly) still."""
    ve, vn = float(v_enu_mps[0]), float(v_enu_mps[1])
    if ve * ve + vn * vn < 1e-6:
        return default_rad
    return float(np.arctan2(ve, vn) % (2 * np.pi))


class Trajectory:
    """Interface: ``sample(t_s) -> (p_enu_m (3,), v_enu_mps (3,), yaw_rad)``."""

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float]:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Waypoints(Trajectory):
    """Straight legs through ``points_enu_m`` (K, 3) at ``speeds_mps`` (K-1,) per leg."""

    points_enu_m: np.ndarray
    speeds_mps: np.ndarray
    loop: bool = False

    def __post_init__(self) -> None:
        pts = np.asarray(self.points_enu_m, float).reshape(-1, 3)
        if self.loop:
            pts = np.vstack([pts, pts[:1]])
        n_legs = len(pts) - 1
        sp = np.broadcast_to(np.asarray(self.speeds_mps, float), (max(n_legs, 1),)).copy()
        if n_legs >= 1 and sp.shape[0] != n_legs:
            raise ValueError("speeds_mps must have one entry per leg")
        if np.any(sp <= 0):
            raise ValueError("leg speeds must be positive")
        seg = np.diff(pts, axis=0)
        length = np.linalg.norm(seg, axis=1)
        durations = length / sp[:n_legs] if n_legs else np.zeros(0)
        object.__setattr__(self, "points_enu_m", pts)
        object.__setattr__(self, "speeds_mps", sp[:n_legs])
        object.__setattr__(self, "_seg", seg)
        object.__setattr__(self, "_t_knots", np.concatenate([[0.0], np.cumsum(durations)]))

    @property
    def period_s(self) -> float:
        return float(self._t_knots[-1])

    def sample(self, t_s: float):
        tk = self._t_knots
        if len(tk) < 2 or tk[-1] <= 0:
            return self.points_enu_m[0].copy(), np.zeros(3), 0.0
        t = float(t_s)
        if self.loop:
            t = t % tk[-1]
        if t >= tk[-1]:  # finished: hover at the last point, facing along the last leg
            last = self._seg[-1]
            return self.points_enu_m[-1].copy(), np.zeros(3), heading_rad(last)
        t = max(t, 0.0)
        i = int(np.searchsorted(tk, t, side="right") - 1)
        i = min(max(i, 0), len(self._seg) - 1)
        dur = tk[i + 1] - tk[i]
        frac = 0.0 if dur <= 0 else (t - tk[i]) / dur
        p = self.points_enu_m[i] + frac * self._seg[i]
        v = self._seg[i] / dur if dur > 0 else np.zeros(3)
        return p, v, heading_rad(v)


@dataclass(frozen=True)
class Hover(Trajectory):
    """Hold ``center_enu_m`` with a sway of ``sway_m`` (per axis) over ``sway_period_s``."""

    center_enu_m: np.ndarray
    sway_m: float = 0.05
    sway_period_s: float = 6.0
    yaw_rad: float = 0.0
    phase_rad: float = 0.0

    def sample(self, t_s: float):
        c = np.asarray(self.center_enu_m, float)
        w = 2 * np.pi / self.sway_period_s
        ph = w * t_s + self.phase_rad
        # Lissajous sway, different rates per axis so it never retraces exactly
        off = self.sway_m * np.array([np.sin(ph), np.sin(1.3 * ph + 1.0), 0.5 * np.sin(0.7 * ph + 2.0)])
        vel = self.sway_m * w * np.array([np.cos(ph), 1.3 * np.cos(1.3 * ph + 1.0), 0.35 * np.cos(0.7 * ph + 2.0)])
        return c + off, vel, float(self.yaw_rad)


@dataclass(frozen=True)
class Circle(Trajectory):
    """Circle of ``radius_m`` about ``center_enu_m`` at ``speed_mps``.

    ``start_bearing_rad`` is the bearing of the start point from the centre (clockwise from
    north); ``clockwise`` is the sense seen from above.
    """

    center_enu_m: np.ndarray
    radius_m: float
    speed_mps: float
    start_bearing_rad: float = 0.0
    clockwise: bool = True

    def sample(self, t_s: float):
        c = np.asarray(self.center_enu_m, float)
        sgn = 1.0 if self.clockwise else -1.0
        w = sgn * self.speed_mps / self.radius_m
        b = self.start_bearing_rad + w * t_s  # bearing clockwise from north
        p = c + self.radius_m * np.array([np.sin(b), np.cos(b), 0.0])
        v = self.radius_m * w * np.array([np.cos(b), -np.sin(b), 0.0])
        return p, v, heading_rad(v)


@dataclass(frozen=True)
class StraightPass(Trajectory):
    """Constant velocity from ``start_enu_m``: ``speed_mps`` along ``heading_rad``, ``climb_mps`` up."""

    start_enu_m: np.ndarray
    heading_rad: float
    speed_mps: float
    climb_mps: float = 0.0

    def sample(self, t_s: float):
        h = self.heading_rad
        v = np.array([self.speed_mps * np.sin(h), self.speed_mps * np.cos(h), self.climb_mps])
        return np.asarray(self.start_enu_m, float) + v * t_s, v, float(h % (2 * np.pi))


def random_manoeuvres(start_enu_m, box_min_enu_m, box_max_enu_m, speed_range_mps: tuple[float, float],
                      duration_s: float, rng: np.random.Generator, min_leg_m: float = 5.0) -> Waypoints:
    """Random legs inside an ENU box, enough to last ``duration_s``.

    Parameters
    ----------
    start_enu_m : (3,) first point, metres.
    box_min_enu_m, box_max_enu_m : (3,) corners of the box the legs stay in, metres.
    speed_range_mps : (lo, hi) leg speeds drawn uniformly, metres per second.
    duration_s : how long the legs must last, seconds.
    rng : seeded generator (the only source of randomness).
    min_leg_m : legs shorter than this are redrawn.
    """
    lo, hi = np.asarray(box_min_enu_m, float), np.asarray(box_max_enu_m, float)
    pts = [np.asarray(start_enu_m, float)]
    speeds: list[float] = []
    t = 0.0
    span = float(np.linalg.norm(hi - lo))
    min_leg = min(min_leg_m, 0.3 * span) if span > 0 else 0.0
    while t < duration_s or not speeds:
        for _ in range(50):
            nxt = rng.uniform(lo, hi)
            if np.linalg.norm(nxt - pts[-1]) >= min_leg:
                break
        s = float(rng.uniform(*speed_range_mps))
        t += max(float(np.linalg.norm(nxt - pts[-1])), 1e-3) / s
        pts.append(nxt)
        speeds.append(s)
    return Waypoints(np.array(pts), np.array(speeds))
