"""Protected zones and the allow-list in the site file: ``[[zones]]`` and ``[[allow]]``.

A zone is a prism: a polygon (WGS84 ``polygon_wgs84_deg`` as ``[lat_deg, lon_deg]`` pairs, or
site ENU ``polygon_enu_m`` as ``[east_m, north_m]``) between ``floor_m`` and ``ceiling_m``,
heights above ``heights_above``: ``"ground"`` (the ground under the zone, at
``ground_alt_m`` metres above the WGS84 ellipsoid; default the site origin's ``alt_m``, i.e.
the origin is at ground level) or ``"origin"`` (the site origin: ENU ``z`` itself). Each zone
has rules (which classes trigger, minimum confidence, minimum time inside, speed band,
severity ``info|warning|critical``), an ``approach_m`` buffer, an optional weekly schedule
(times of day in a named time zone; no schedule: always active), entry/exit probability
thresholds, and a reference point for the range/bearing alerts carry.

An ``[[allow]]`` entry is an authorised flight: zones, time windows (absolute ``from``/``until``
datetimes and/or a daily schedule), optionally classes and identifiers; a matching track's
zone events are ``info``. Validation is strict like the rest of the site file (field paths
such as ``zones.0.rules.1.speed_mps``); :func:`zone_reference_problems` checks the names
across the file (duplicate zones, allow entries naming unknown zones, unknown reference
rooftops) on the raw mapping, for :mod:`common.config_checks`.
"""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np
from pydantic import Field, field_validator, model_validator

from common.config_checks import StrictBase

__all__ = ["AllowEntry", "DAYS", "Schedule", "ZoneConfig", "ZoneRule", "inside_polygon", "prism_enu",
           "zone_reference_problems"]

DAYS = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")
Ident = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
HHMM = Annotated[str, Field(pattern=r"^([01][0-9]|2[0-3]):[0-5][0-9]$|^24:00$")]
TRIGGER_CLASSES = ("helicopter", "quadrotor", "bird", "airplane", "unknown")


class Schedule(StrictBase):
    """Weekly times: ``days`` (mon..sun), ``start``..``end`` local time (``end`` before ``start``
    runs past midnight), in ``timezone`` (an IANA name)."""

    days: list[Literal["mon", "tue", "wed", "thu", "fri", "sat", "sun"]] = list(DAYS)
    start: HHMM = "00:00"
    end: HHMM = "24:00"
    timezone: str = "UTC"

    @field_validator("timezone")
    @classmethod
    def _known_tz(cls, v: str) -> str:
        try:
            ZoneInfo(v)
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"unknown time zone {v!r} (an IANA name such as 'Europe/London' or 'UTC')") from None
        return v

    def active(self, stamp_ns: int) -> bool:
        """Whether the schedule covers the instant ``stamp_ns`` (ns since the Unix epoch, UTC)."""
        t = dt.datetime.fromtimestamp(stamp_ns * 1e-9, ZoneInfo(self.timezone))
        minute = t.hour * 60 + t.minute
        start, end = (int(x[:2]) * 60 + int(x[3:]) for x in (self.start, self.end))
        if start <= end:
            return DAYS[t.weekday()] in self.days and start <= minute < end
        if minute >= start:  # overnight: the evening part belongs to the listed day
            return DAYS[t.weekday()] in self.days
        return minute < end and DAYS[(t.weekday() - 1) % 7] in self.days


class ZoneRule(StrictBase):
    """When a track in the zone alerts, and how loudly."""

    name: Ident
    classes: Annotated[list[Literal["helicopter", "quadrotor", "bird", "airplane", "unknown"]],
                       Field(min_length=1)] = Field(description="labels that trigger the rule")
    min_confidence: float = Field(0.5, ge=0, le=1, description="belief score of the label needed")
    min_inside_s: float = Field(0.0, ge=0, le=86_400, description="time inside before the rule fires (loitering), s")
    speed_mps: Vec2 = Field([0.0, 1000.0], description="[low, high] horizontal+vertical speed band, m/s")
    severity: Literal["info", "warning", "critical"]
    renotify_s: float = Field(30.0, ge=0, le=86_400, description="critical and unacknowledged: re-notify period, s")
    max_renotify: int = Field(20, ge=0, le=10_000, description="at most this many re-notifications")

    @model_validator(mode="after")
    def _band(self) -> ZoneRule:
        lo, hi = self.speed_mps
        if not 0 <= lo <= hi:
            raise ValueError(f"speed_mps must be [low, high] with 0 <= low <= high, got {self.speed_mps}")
        return self


class ZoneConfig(StrictBase):
    """One protected zone (see the module docstring for the frames)."""

    name: Ident
    polygon_wgs84_deg: Annotated[list[Vec2], Field(min_length=3, max_length=64)] | None = Field(
        None, description="[lat_deg, lon_deg] vertices (WGS84)")
    polygon_enu_m: Annotated[list[Vec2], Field(min_length=3, max_length=64)] | None = Field(
        None, description="[east_m, north_m] vertices in the site ENU frame (alternative)")
    floor_m: float = Field(0.0, ge=-1000, le=20_000, description="bottom of the zone, metres above heights_above")
    ceiling_m: float = Field(ge=-1000, le=20_000, description="top of the zone, metres above heights_above")
    heights_above: Literal["ground", "origin"] = "ground"
    ground_alt_m: float | None = Field(
        None, ge=-500, le=9000, description="ground height above the WGS84 ellipsoid (default: the site origin's)")
    approach_m: float = Field(50.0, ge=0, le=10_000, description="approach buffer around the zone, metres")
    p_enter: float = Field(0.5, gt=0, lt=1, description="probability inside at which a track enters")
    p_exit: float = Field(0.3, gt=0, lt=1, description="probability inside below which it leaves")
    camera_range_m: float = Field(400.0, gt=5, le=20_000, description="bearing-only tracks: ray segment length, m")
    schedule: list[Schedule] = Field([], description="when the zone is active (empty: always)")
    reference: str = Field("centroid", description="range/bearing from: 'centroid', 'origin' or a rooftop id")
    rules: Annotated[list[ZoneRule], Field(min_length=1, max_length=32)]

    @field_validator("polygon_wgs84_deg")
    @classmethod
    def _lat_lon(cls, v):
        if v is not None:
            for i, (lat, lon) in enumerate(v):
                if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                    raise ValueError(f"vertex {i} [{lat}, {lon}] is not [lat_deg, lon_deg]")
        return v

    @model_validator(mode="after")
    def _shape(self) -> ZoneConfig:
        if (self.polygon_wgs84_deg is None) == (self.polygon_enu_m is None):
            raise ValueError("give exactly one of polygon_wgs84_deg or polygon_enu_m")
        if self.ceiling_m <= self.floor_m:
            raise ValueError(f"ceiling_m ({self.ceiling_m}) must be above floor_m ({self.floor_m})")
        if self.p_exit > self.p_enter:
            raise ValueError(f"p_exit ({self.p_exit}) must not exceed p_enter ({self.p_enter})")
        if self.ground_alt_m is not None and self.heights_above != "ground":
            raise ValueError("ground_alt_m only applies with heights_above = 'ground'")
        pts = self.polygon_enu_m or [[lon, lat] for lat, lon in self.polygon_wgs84_deg]  # area sign only
        if _self_intersecting(pts):
            raise ValueError("the polygon's edges cross (give the vertices in order around it)")
        if abs(_area(pts)) < 1e-12:
            raise ValueError("the polygon has no area (repeated or collinear vertices)")
        names = [r.name for r in self.rules]
        if len(set(names)) != len(names):
            raise ValueError("rule names must be unique within a zone")
        return self


class AllowEntry(StrictBase):
    """An authorised flight: inside ``zones`` during a window, optionally only these classes
    or identifiers (identifiers match only a track associated with one)."""

    name: Ident
    zones: Annotated[list[Ident], Field(min_length=1)]
    from_: dt.datetime | None = Field(None, alias="from", description="start (TOML offset datetime)")
    until: dt.datetime | None = Field(None, description="end (TOML offset datetime)")
    schedule: list[Schedule] = Field([], description="recurring windows (with or instead of from/until)")
    classes: list[Literal["helicopter", "quadrotor", "bird", "airplane", "unknown"]] = []
    identifiers: list[Annotated[str, Field(min_length=1, max_length=64)]] = []

    model_config = {**StrictBase.model_config, "populate_by_name": True}

    @model_validator(mode="after")
    def _window(self) -> AllowEntry:
        for name in ("from_", "until"):
            t = getattr(self, name)
            if t is not None and t.tzinfo is None:
                raise ValueError(f"{name.rstrip('_')}: give an offset (e.g. 2026-05-01T09:00:00Z), not a local time")
        if (self.from_ is None) != (self.until is None):
            raise ValueError("give both from and until, or neither")
        if self.from_ is not None and self.until <= self.from_:
            raise ValueError("until must be after from")
        if self.from_ is None and not self.schedule:
            raise ValueError("an allow entry needs a window: from/until or a schedule")
        return self

    def active(self, stamp_ns: int) -> bool:
        """Whether ``stamp_ns`` (ns since the epoch) lies in one of the entry's windows."""
        if self.from_ is not None:
            if int(self.from_.timestamp() * 1e9) <= stamp_ns < int(self.until.timestamp() * 1e9):
                return True
        return any(s.active(stamp_ns) for s in self.schedule)


def _area(pts) -> float:
    return 0.5 * sum(x1 * y2 - x2 * y1 for (x1, y1), (x2, y2) in zip(pts, [*pts[1:], pts[0]]))


def _self_intersecting(pts) -> bool:
    """Whether two non-adjacent edges of the closed polygon cross (O(K^2), K <= 64)."""
    k = len(pts)
    edges = [(pts[i], pts[(i + 1) % k]) for i in range(k)]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    for i in range(k):
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue
            (p1, p2), (q1, q2) = edges[i], edges[j]
            if cross(p1, p2, q1) * cross(p1, p2, q2) < 0 and cross(q1, q2, p1) * cross(q1, q2, p2) < 0:
                return True
    return False


def zone_reference_problems(data: dict) -> list[tuple[str, str]]:
    """Name problems of the raw ``zones`` / ``allow`` lists, each at the path of the item at fault."""
    out: list[tuple[str, str]] = []
    zones = [z for z in data.get("zones", []) if isinstance(z, dict)] if isinstance(data.get("zones"), list) else []
    roofs = {r.get("id") for r in data.get("rooftops", []) if isinstance(r, dict) and isinstance(r.get("id"), str)} \
        if isinstance(data.get("rooftops"), list) else set()
    seen: dict[str, int] = {}
    for i, z in enumerate(zones):
        name = z.get("name")
        if isinstance(name, str):
            if name in seen:
                out.append((f"zones.{i}.name", f"duplicate zone name {name!r} (also zones.{seen[name]}.name)"))
            seen.setdefault(name, i)
        ref = z.get("reference", "centroid")
        if isinstance(ref, str) and ref not in ("centroid", "origin") and ref not in roofs:
            out.append((f"zones.{i}.reference", f"{ref!r} is not 'centroid', 'origin' or a rooftop id"))
    allow = data.get("allow", [])
    for i, a in enumerate(allow if isinstance(allow, list) else []):
        if not isinstance(a, dict) or not isinstance(a.get("zones"), list):
            continue
        for j, zn in enumerate(a["zones"]):
            if isinstance(zn, str) and zn not in seen:
                why = f"names unknown zone {zn!r} (zones: {', '.join(seen) or 'none'})"
                out.append((f"allow.{i}.zones.{j}", why))
    return out


def prism_enu(zone: ZoneConfig, origin) -> tuple[np.ndarray, float, float]:
    """A zone in the site frame: (polygon (K, 2) ENU east/north metres, floor z m, ceiling z m).

    ``origin`` is the site's :class:`common.config.Wgs84` origin; WGS84 vertices go through
    pymap3d (at the origin's height); heights above ``ground`` are shifted by the ground's
    ellipsoid height less the origin's.
    """
    if zone.polygon_enu_m is not None:
        poly = np.asarray(zone.polygon_enu_m, float)
    else:
        from common.geodesy import geodetic2enu

        ll = np.asarray(zone.polygon_wgs84_deg, float)
        poly = geodetic2enu(ll[:, 0], ll[:, 1], origin.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)[:, :2]
    base = 0.0
    if zone.heights_above == "ground":
        base = (origin.alt_m if zone.ground_alt_m is None else zone.ground_alt_m) - origin.alt_m
    return poly, base + zone.floor_m, base + zone.ceiling_m


def inside_polygon(poly_m: np.ndarray, xy_m: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon: ``xy_m`` (N, 2) against ``poly_m`` (K, 2), same frame -> (N,) bool."""
    xy = np.asarray(xy_m, float).reshape(-1, 2)
    a, b = np.asarray(poly_m, float), np.roll(np.asarray(poly_m, float), -1, axis=0)
    px, py = xy[:, None, 0], xy[:, None, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    crosses = ((a[:, 1] > py) != (b[:, 1] > py)) & (px < x_cross)
    return (crosses.sum(-1) % 2) == 1
