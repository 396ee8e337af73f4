"""What ``uavfuse alerts`` shows: filters, the history/live merge, the live table, JSON lines.

* :class:`AlertFilter` -- labels, minimum confidence, ``--within E,N,R`` and ``--polygon``
  (ENU metres; alerts without a 3D position never pass a region filter), and (schema
  version 3) ``--zone`` (the alert's zones or its zone event's zone) and ``--severity`` (at
  least this severity; a version-1/2 alert has none and passes only without the filter).
* :class:`AlertMerger` -- history then live, every ``alert_id`` once.
* :class:`AlertTable` -- the latest alert per track as a fixed-width table: id, label,
  confidence, ENU position, speed, severity, zones, sensors, age, state; severities coloured
  only when ``colour`` is set (the command sets it on a TTY only).
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import dataclass

import numpy as np

from common.messages import SEVERITIES, Alert
from common.zones_config import inside_polygon

__all__ = ["AlertFilter", "AlertMerger", "AlertTable", "alert_json", "parse_duration_s", "parse_polygon"]

COLOURS = {"info": "", "warning": "\x1b[33m", "critical": "\x1b[1;31m"}  # ANSI: yellow, bold red
RESET = "\x1b[0m"


def parse_duration_s(text: str) -> float:
    """``"90"``, ``"90s"``, ``"10m"``, ``"2h"``, ``"1d"`` -> seconds; ValueError otherwise."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smhd]?)\s*", str(text))
    if not m:
        raise ValueError(f"not a duration: {text!r} (use e.g. 30s, 10m, 2h)")
    return float(m.group(1)) * {"": 1, "s": 1, "m": 60, "h": 3600, "d": 86400}[m.group(2)]


def parse_polygon(text: str) -> np.ndarray:
    """``"E,N E,N E,N"`` (or ``;``-separated) -> (K, 2) ENU metres, K >= 3."""
    pts = [p for p in re.split(r"[;\s]+", text.strip()) if p]
    try:
        arr = np.array([[float(x) for x in p.split(",")] for p in pts], float)
    except ValueError:
        raise ValueError(f"not a polygon: {text!r} (use \"E,N E,N E,N\")") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 3 or not np.all(np.isfinite(arr)):
        raise ValueError("a polygon needs at least three E,N vertices")
    return arr


@dataclass(frozen=True)
class AlertFilter:
    """Which alerts to show. ``labels`` empty means all; region filters need a position."""

    labels: frozenset[str] = frozenset()
    min_confidence: float = 0.0
    within_enu_m: tuple[float, float, float] | None = None  # (east, north, radius), metres
    polygon_enu_m: np.ndarray | None = None  # (K, 2)
    zones: frozenset[str] = frozenset()       # any of these zones (empty: all)
    min_severity: str | None = None           # info < warning < critical

    def __call__(self, alert: Alert) -> bool:
        if self.labels and alert.label not in self.labels:
            return False
        if alert.confidence < self.min_confidence:
            return False
        if self.zones and not (self.zones & {*alert.zones, *([alert.zone] if alert.zone else [])}):
            return False
        if self.min_severity is not None and (alert.severity is None or SEVERITIES.index(alert.severity)
                                              < SEVERITIES.index(self.min_severity)):
            return False
        if self.within_enu_m is not None or self.polygon_enu_m is not None:
            if alert.p_enu_m is None:
                return False
            e, n = alert.p_enu_m[0], alert.p_enu_m[1]
            if self.within_enu_m is not None:
                ce, cn, r = self.within_enu_m
                if math.hypot(e - ce, n - cn) > r:
                    return False
            if self.polygon_enu_m is not None and not inside_polygon(self.polygon_enu_m, [[e, n]])[0]:
                return False
        return True


class AlertMerger:
    """History-then-live merge by ``alert_id``: every alert once, none missing.

    Live alerts that arrive before the history is in are buffered (:meth:`live`); when the
    history comes (:meth:`history`), it is emitted in order, then the buffered live alerts
    not already in it. After that, live alerts pass straight through (duplicates dropped).
    """

    def __init__(self, replaying: bool):
        self._seen: set[int] = set()
        self._buffer: list[Alert] | None = [] if replaying else None

    def live(self, alert: Alert) -> list[Alert]:
        if self._buffer is not None:
            self._buffer.append(alert)
            return []
        return self._emit([alert])

    def history(self, alerts: list[Alert]) -> list[Alert]:
        ordered = sorted(alerts, key=lambda a: (a.published_ns, a.alert_id))
        buffered = self._buffer or []
        self._buffer = None
        return self._emit(ordered + sorted(buffered, key=lambda a: (a.published_ns, a.alert_id)))

    def _emit(self, alerts: list[Alert]) -> list[Alert]:
        out = []
        for a in alerts:
            if a.alert_id in self._seen:
                continue
            self._seen.add(a.alert_id)
            out.append(a)
        return out


def alert_json(alert: Alert) -> str:
    d = alert.model_dump(mode="json")
    if alert.v_enu_mps is not None:
        d["speed_mps"] = round(float(np.linalg.norm(alert.v_enu_mps)), 3)
    return json.dumps(d, separators=(",", ":"))


class AlertTable:
    """The latest alert per track, formatted as a fixed-width table (``colour``: ANSI severities)."""

    HEADER = f"{'id':>5} {'label':<10} {'conf':>5} {'position E,N,U (m)':>24} {'speed':>6} {'severity':<8} " \
             f"{'zones':<16} {'sensors':<24} {'age':>6} state"
    STATES = {"new": "NEW *", "update": "tracking", "lost": "lost", "zone_enter": "ENTERED {zone}",
              "zone_dwell": "IN {zone} ({rule})", "zone_exit": "left {zone}", "zone_approach": "approaching {zone}",
              "ack": "acknowledged by {by}", "escalate": "UNACKNOWLEDGED #{about} ({n})"}

    def __init__(self, keep_lost_s: float = 10.0, colour: bool = False):
        self.rows: dict[int, tuple[Alert, float]] = {}  # track id -> (alert, wall time it arrived)
        self.keep_lost_s = keep_lost_s
        self.colour = colour

    def update(self, alert: Alert, now_s: float) -> None:
        self.rows[alert.track_id] = (alert, now_s)

    def lines(self, now_s: float) -> list[str]:
        for tid, (a, t) in list(self.rows.items()):
            if a.event == "lost" and now_s - t > self.keep_lost_s:
                del self.rows[tid]
        out = [self.HEADER]
        for tid in sorted(self.rows):
            a, t = self.rows[tid]
            pos = "ray only" if a.p_enu_m is None else "{:8.1f},{:7.1f},{:6.1f}".format(*a.p_enu_m)
            speed = "-" if a.v_enu_mps is None else f"{np.linalg.norm(a.v_enu_mps):5.1f}"
            age_s = max(0.0, time.time() - a.stamp_ns / 1e9)
            sensors = ",".join(a.sensors)
            sensors = sensors if len(sensors) <= 24 else sensors[:21] + "..."
            zones = ",".join(a.zones) or "-"
            zones = zones if len(zones) <= 16 else zones[:13] + "..."
            sev = a.severity or "-"
            state = self.STATES[a.event].format(zone=a.zone, rule=a.zone_rule, by=a.ack_by, about=a.about_alert_id,
                                                n=a.renotify)
            if a.possible:
                state += " (possible: bearing only)"
            if a.allowed:
                state += f" (allowed: {a.allowed})"
            if a.degraded:
                state += f" (degraded: {','.join(a.degraded)})"
            row = (f"{a.track_id:>5} {a.label:<10} {a.confidence:5.2f} {pos:>24} {speed:>6} {sev:<8} {zones:<16} "
                   f"{sensors:<24} {age_s:5.1f}s {state}")
            if self.colour and COLOURS.get(sev):
                row = COLOURS[sev] + row + RESET
            out.append(row)
        return out
