"""Scenario files: which site, how long, what light and weather, which targets fly where.

A scenario is a TOML file validated with strict pydantic models (``extra="forbid"``); every
problem is reported by field path through :class:`common.config.ConfigError`, like a site
file. Loading (:func:`load_scenario`) resolves the site path relative to the scenario file
and builds a :class:`Scenario`, whose :meth:`Scenario.states_at` gives every target's
:class:`simulators.targets.TargetState` at scenario time ``t_s`` -- deterministic for the
seed (each target draws its physics and random legs from its own generator seeded with
``(seed, target index)``).

Format::

    [scenario]
    name = "paper-good-short"
    site = "../sites/paper.toml"       # relative to this file
    duration_s = 20.0
    seed = 1
    light = "day"                      # "day" | "dusk" | "night" or a level in lux
    weather = "clear"                  # "clear" | "haze" | "rain"
    scenery = false                    # optional: ground, fields, trees, buildings below the horizon
    description = "..."
    camera_fps = 2.0                   # optional: play cameras / radars slower than the site
    radar_dwell_rate_hz = 1.0          #   config says (to fit a CPU budget)

    [[targets]]
    class = "helicopter"               # "helicopter" | "quadrotor" | "bird" | "airplane"
    start_s = 0.0                      # optional appearance window
    end_s = 20.0
    params = { blades = 2, rate_hz = 30.0 }    # optional overrides of draw_params
    trajectory = { type = "hover", center_enu_m = [0.0, 4.0, 2.3] }

Trajectory tables (``type``): ``waypoints`` (``points_enu_m``, ``speed_mps`` scalar or per leg,
``loop``), ``hover`` (``center_enu_m``, ``sway_m``, ``sway_period_s``, ``yaw_deg``), ``circle``
(``center_enu_m``, ``radius_m``, ``speed_mps``, ``start_bearing_deg``, ``clockwise``),
``straight`` (``start_enu_m``, ``heading_deg`` and ``speed_mps``, or ``end_enu_m`` and
``speed_mps``; ``climb_mps``), ``random`` (``start_enu_m``, ``box_min_enu_m``,
``box_max_enu_m``, ``speed_mps = [lo, hi]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from common.config import ConfigError, SiteConfig, _problems, load_site, load_toml
from simulators.targets import TargetParams, TargetState, draw_params
from simulators.trajectories import (
    Circle,
    Hover,
    StraightPass,
    Trajectory,
    Waypoints,
    random_manoeuvres,
)

__all__ = ["LIGHT_PRESETS_LUX", "Scenario", "ScenarioFile", "load_scenario", "validate_scenario"]

# Illuminance of the named light conditions, lux: the camera simulator's presets when it is
# installed (one definition), else the same values (overcast day, civil twilight, urban night).
try:
    from simulators.environment import PRESETS as LIGHT_PRESETS_LUX
except ImportError:  # pragma: no cover - the renderer package is part of this repository
    LIGHT_PRESETS_LUX = {"day": 10_000.0, "dusk": 50.0, "night": 1.0}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, populate_by_name=True)


Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class WaypointsSpec(_Strict):
    type: Literal["waypoints"]
    points_enu_m: Annotated[list[Vec3], Field(min_length=2, max_length=1000)]
    speed_mps: float | list[Annotated[float, Field(gt=0, le=150)]] = Field(
        description="leg speed, metres per second: one value or one per leg")
    loop: bool = False

    @model_validator(mode="after")
    def _speeds(self) -> WaypointsSpec:
        legs = len(self.points_enu_m) - 1 + (1 if self.loop else 0)
        if isinstance(self.speed_mps, list):
            if len(self.speed_mps) != legs:
                raise ValueError(f"speed_mps has {len(self.speed_mps)} entries; the path has {legs} legs")
        elif not 0 < self.speed_mps <= 150:
            raise ValueError("speed_mps must be within (0, 150] m/s")
        return self

    def build(self, duration_s: float, rng: np.random.Generator) -> Trajectory:
        return Waypoints(np.array(self.points_enu_m), np.asarray(self.speed_mps, float), self.loop)


class HoverSpec(_Strict):
    type: Literal["hover"]
    center_enu_m: Vec3
    sway_m: float = Field(0.05, ge=0, le=50, description="sway amplitude per axis, metres")
    sway_period_s: float = Field(6.0, gt=0.1, le=600)
    yaw_deg: float = Field(0.0, ge=-360, le=360)

    def build(self, duration_s: float, rng: np.random.Generator) -> Trajectory:
        return Hover(np.array(self.center_enu_m), self.sway_m, self.sway_period_s, math.radians(self.yaw_deg),
                     float(rng.uniform(0, 2 * np.pi)))


class CircleSpec(_Strict):
    type: Literal["circle"]
    center_enu_m: Vec3
    radius_m: float = Field(gt=0, le=10_000)
    speed_mps: float = Field(gt=0, le=150)
    start_bearing_deg: float = Field(0.0, ge=-360, le=360)
    clockwise: bool = True

    def build(self, duration_s: float, rng: np.random.Generator) -> Trajectory:
        return Circle(np.array(self.center_enu_m), self.radius_m, self.speed_mps,
                      math.radians(self.start_bearing_deg), self.clockwise)


class StraightSpec(_Strict):
    type: Literal["straight"]
    start_enu_m: Vec3
    speed_mps: float = Field(gt=0, le=150)
    heading_deg: float | None = Field(None, ge=-360, le=360, description="clockwise from north")
    end_enu_m: Vec3 | None = Field(None, description="alternative to heading_deg: fly towards this point")
    climb_mps: float = Field(0.0, ge=-50, le=50)

    @model_validator(mode="after")
    def _direction(self) -> StraightSpec:
        if (self.heading_deg is None) == (self.end_enu_m is None):
            raise ValueError("give exactly one of heading_deg or end_enu_m")
        return self

    def build(self, duration_s: float, rng: np.random.Generator) -> Trajectory:
        if self.end_enu_m is not None:
            d = np.subtract(self.end_enu_m, self.start_enu_m)
            horiz = float(np.hypot(d[0], d[1]))
            if horiz < 1e-9:
                raise ValueError("end_enu_m must differ horizontally from start_enu_m")
            t_total = float(np.linalg.norm(d)) / self.speed_mps
            heading = math.atan2(d[0], d[1])
            return StraightPass(np.array(self.start_enu_m), heading, horiz / t_total, d[2] / t_total)
        return StraightPass(np.array(self.start_enu_m), math.radians(self.heading_deg), self.speed_mps,
                            self.climb_mps)


class RandomSpec(_Strict):
    type: Literal["random"]
    start_enu_m: Vec3
    box_min_enu_m: Vec3
    box_max_enu_m: Vec3
    speed_mps: Annotated[list[Annotated[float, Field(gt=0, le=150)]], Field(min_length=2, max_length=2)] = [3.0, 8.0]

    @model_validator(mode="after")
    def _box(self) -> RandomSpec:
        if any(lo > hi for lo, hi in zip(self.box_min_enu_m, self.box_max_enu_m)):
            raise ValueError("box_min_enu_m must be <= box_max_enu_m on every axis")
        if self.speed_mps[0] > self.speed_mps[1]:
            raise ValueError("speed_mps must be [lo, hi] with lo <= hi")
        return self

    def build(self, duration_s: float, rng: np.random.Generator) -> Trajectory:
        return random_manoeuvres(self.start_enu_m, self.box_min_enu_m, self.box_max_enu_m,
                                 tuple(self.speed_mps), duration_s, rng)


TrajectorySpec = Annotated[WaypointsSpec | HoverSpec | CircleSpec | StraightSpec | RandomSpec,
                           Field(discriminator="type")]


class TargetOverrides(_Strict):
    """Physical parameters fixed instead of drawn (see :func:`simulators.targets.draw_params`)."""

    blades: int | None = Field(None, ge=1, le=8, description="blades per rotor")
    blade_length_m: float | None = Field(None, gt=0.01, le=2.0, description="main rotor blade length, metres")
    rate_hz: float | None = Field(None, gt=0, le=400, description="rotor rotation rate, rev/s")
    wing_span_m: float | None = Field(None, gt=0.05, le=80.0,
                                      description="wing span, metres (a bird: at most 3 m; an airplane: 5-80 m)")
    flap_rate_hz: float | None = Field(None, gt=0, le=30, description="bird flapping rate, Hz")


_CLASS_KEYS = {
    "helicopter": {"blades", "blade_length_m", "rate_hz"},
    "quadrotor": {"blades", "blade_length_m", "rate_hz"},
    "bird": {"wing_span_m", "flap_rate_hz"},
    "airplane": {"wing_span_m"},
}
_SPAN_M = {"bird": (0.05, 3.0), "airplane": (5.0, 80.0)}  # physical wing spans per class, metres


class TargetSpec(_Strict):
    id: int | None = Field(None, ge=0, lt=2**31, description="target id (default: 1-based index)")
    cls: Literal["helicopter", "quadrotor", "bird", "airplane"] = Field(alias="class")
    start_s: float = Field(0.0, ge=0, description="appears at this scenario time, seconds")
    end_s: float | None = Field(None, gt=0, description="disappears after this time (default: never)")
    params: TargetOverrides = TargetOverrides()
    trajectory: TrajectorySpec

    @model_validator(mode="after")
    def _consistent(self) -> TargetSpec:
        given = {k for k, v in self.params.model_dump().items() if v is not None}
        bad = given - _CLASS_KEYS[self.cls]
        if bad:
            raise ValueError(f"params {sorted(bad)} do not apply to a {self.cls}")
        span = self.params.wing_span_m
        if span is not None and not _SPAN_M[self.cls][0] < span <= _SPAN_M[self.cls][1]:
            raise ValueError(f"a {self.cls}'s wing_span_m must lie in {_SPAN_M[self.cls]} m")
        if self.cls == "airplane" and self.trajectory.type == "hover":
            raise ValueError("an airplane cannot hover (use straight, waypoints or circle)")
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError("end_s must be after start_s")
        if self.params.blade_length_m is not None and self.params.rate_hz is not None:
            tip = 2 * math.pi * self.params.blade_length_m * self.params.rate_hz
            if tip > 160.0:
                raise ValueError(f"blade tip speed {tip:.0f} m/s is not physical (keep it under ~150 m/s)")
        return self


class ScenarioInfo(_Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
    site: str = Field(description="site TOML, relative to the scenario file")
    duration_s: float = Field(gt=0, le=24 * 3600)
    seed: int = Field(0, ge=0, lt=2**63)
    light: Literal["day", "dusk", "night"] | Annotated[float, Field(gt=0, le=200_000)] = Field(
        "day", description="named light condition or illuminance in lux")
    weather: Literal["clear", "haze", "rain"] = "clear"
    scenery: bool = Field(False, description="cameras also see ground scenery below the horizon "
                          "(fields, treelines, buildings: simulators.scenery)")
    description: str = ""
    camera_fps: float | None = Field(None, gt=0, le=240, description="play every camera at this rate "
                                     "instead of its configured fps (CPU budget), frames per second")
    radar_dwell_rate_hz: float | None = Field(None, gt=0, le=100, description="play every radar at this "
                                              "dwell rate instead of its configured one, dwells per second")


class ScenarioFile(_Strict):
    scenario: ScenarioInfo
    targets: Annotated[list[TargetSpec], Field(min_length=1, max_length=256)]

    @model_validator(mode="after")
    def _ids(self) -> ScenarioFile:
        ids = [t.id if t.id is not None else i + 1 for i, t in enumerate(self.targets)]
        if len(set(ids)) != len(ids):
            raise ValueError("target ids must be unique")
        return self


@dataclass
class _Target:
    target_id: int
    params: TargetParams
    trajectory: Trajectory
    start_s: float
    end_s: float


@dataclass
class Scenario:
    """A loaded scenario: the validated file, its site and its targets ready to sample.

    Attributes
    ----------
    spec : the validated file.
    site : the site it flies over.
    path : where it was loaded from (None when built from a mapping).
    site_path : the site file (absolute), what agents are started with.
    """

    spec: ScenarioFile
    site: SiteConfig
    path: Path | None = None
    site_path: Path | None = None
    _targets: list[_Target] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        dur = self.spec.scenario.duration_s
        for i, t in enumerate(self.spec.targets):
            rng = np.random.default_rng([self.spec.scenario.seed, i])
            fixed = {k: v for k, v in t.params.model_dump().items() if v is not None}
            params = draw_params(t.cls, rng, **fixed)
            traj = t.trajectory.build(dur, rng)
            tid = t.id if t.id is not None else i + 1
            self._targets.append(_Target(tid, params, traj, t.start_s, dur if t.end_s is None else t.end_s))

    # -- scenario-wide facts ---------------------------------------------------------
    @property
    def name(self) -> str:
        return self.spec.scenario.name

    @property
    def duration_s(self) -> float:
        return self.spec.scenario.duration_s

    @property
    def seed(self) -> int:
        return self.spec.scenario.seed

    @property
    def weather(self) -> str:
        return self.spec.scenario.weather

    @property
    def scenery(self) -> bool:
        return self.spec.scenario.scenery

    @property
    def light_lux(self) -> float:
        light = self.spec.scenario.light
        return float(LIGHT_PRESETS_LUX[light] if isinstance(light, str) else light)

    @property
    def target_params(self) -> dict[int, TargetParams]:
        return {t.target_id: t.params for t in self._targets}

    @property
    def appearances(self) -> dict[int, tuple[str, float, float]]:
        """Target id -> (class, start_s, end_s): when each target is in the scenario."""
        return {t.target_id: (t.params.cls, t.start_s, t.end_s) for t in self._targets}

    @property
    def sensor_rates_hz(self) -> dict[str, float]:
        """Sensor id -> the rate playback uses (frames or dwells per second)."""
        info = self.spec.scenario
        out = {c.id: info.camera_fps or c.fps for c in self.site.cameras}
        out.update({r.id: info.radar_dwell_rate_hz or r.dwell_rate_hz for r in self.site.radars})
        return out

    def environment(self):
        """The camera renderer's :class:`simulators.environment.Environment` for this light and weather."""
        from simulators.environment import Environment  # written by the camera-simulator engineer

        return Environment(light_lux=self.light_lux, weather=self.weather)

    # -- sampling --------------------------------------------------------------------
    def states_at(self, t_s: float) -> list[TargetState]:
        """Every target present at scenario time ``t_s`` (seconds; ``start_s <= t_s < end_s``), in target order."""
        out = []
        for tgt in self._targets:
            if not (tgt.start_s <= t_s < tgt.end_s):
                continue
            p, v, yaw = tgt.trajectory.sample(t_s - tgt.start_s)
            out.append(TargetState(tgt.target_id, tgt.params, float(t_s), np.asarray(p, float),
                                   np.asarray(v, float), float(yaw)))
        return out


def validate_scenario(data: dict, source: str = "<scenario>") -> ScenarioFile:
    """Validate a parsed TOML mapping or raise :class:`ConfigError` (problems by field path)."""
    try:
        spec = ScenarioFile.model_validate(data)
    except ValidationError as err:
        raise ConfigError(source, _problems(err)) from None
    # build every trajectory once so geometric problems (a zero-length pass) surface here
    problems = []
    for i, t in enumerate(spec.targets):
        try:
            t.trajectory.build(spec.scenario.duration_s, np.random.default_rng(0))
        except ValueError as err:
            problems.append((f"targets.{i}.trajectory", str(err)))
    if problems:
        raise ConfigError(source, problems)
    return spec


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML and its site; raises :class:`ConfigError`."""
    p = Path(path)
    spec = validate_scenario(load_toml(p), str(p))
    site_path = Path(spec.scenario.site)
    if not site_path.is_absolute():
        site_path = p.resolve().parent / site_path
    if not site_path.is_file():
        raise ConfigError(str(p), [("scenario.site", f"site file {site_path} does not exist")])
    return Scenario(spec, load_site(site_path), p, site_path)
