"""``uavfuse alerts``: watch the fusion service's alerts live.

On a terminal the alerts are a table redrawn in place (one row per track: id, label,
confidence, position, speed, sensors, age, state), with a visible ``NEW`` flag and a
terminal bell when a track first appears; with ``--json`` or when stdout is piped, one JSON
object per alert per line. Filters: ``--label`` (repeatable), ``--min-confidence``,
``--within E,N,R`` (horizontal radius around an ENU point, metres) and ``--polygon
"E,N E,N E,N ..."`` (ENU metres). Alerts without a 3D position (single-camera rays) never
pass a region filter.

``--since 10m`` replays the fusion history first and then goes live with no gap and no
duplicate: subscribe first and buffer, query the history queryable
(``since_ns``/``until_ns``/``label`` parameters), emit the history, then the buffered live
alerts, skipping every ``alert_id`` already shown (:class:`AlertMerger`).

Exit codes: 0 on Ctrl-C/SIGTERM, 2 bad arguments or config, 3 router unreachable.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import sys
import time
from dataclasses import dataclass

import numpy as np

from common import exitcodes, keys
from common.codec import WireError, decode
from common.logs import RejectCounter, kv, setup_logging
from common.messages import CLASSES, Alert

__all__ = ["AlertFilter", "AlertMerger", "AlertTable", "add_arguments", "parse_duration_s", "parse_polygon", "run"]

log = logging.getLogger("uavfuse.alerts")
BELL = "\a"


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


def _inside_polygon(e: float, n: float, poly: np.ndarray) -> bool:
    """Even-odd rule point-in-polygon test (ENU metres)."""
    inside = False
    k = len(poly)
    for i in range(k):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % k]
        if (y1 > n) != (y2 > n) and e < x1 + (n - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


@dataclass(frozen=True)
class AlertFilter:
    """Which alerts to show. ``labels`` empty means all; region filters need a position."""

    labels: frozenset[str] = frozenset()
    min_confidence: float = 0.0
    within_enu_m: tuple[float, float, float] | None = None  # (east, north, radius), metres
    polygon_enu_m: np.ndarray | None = None  # (K, 2)

    def __call__(self, alert: Alert) -> bool:
        if self.labels and alert.label not in self.labels:
            return False
        if alert.confidence < self.min_confidence:
            return False
        if self.within_enu_m is not None or self.polygon_enu_m is not None:
            if alert.p_enu_m is None:
                return False
            e, n = alert.p_enu_m[0], alert.p_enu_m[1]
            if self.within_enu_m is not None:
                ce, cn, r = self.within_enu_m
                if math.hypot(e - ce, n - cn) > r:
                    return False
            if self.polygon_enu_m is not None and not _inside_polygon(e, n, self.polygon_enu_m):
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
    """The latest alert per track, formatted as a fixed-width table."""

    HEADER = f"{'id':>5} {'label':<10} {'conf':>5} {'position E,N,U (m)':>24} {'speed':>6} {'sensors':<28} " \
             f"{'age':>6} state"

    def __init__(self, keep_lost_s: float = 10.0):
        self.rows: dict[int, tuple[Alert, float]] = {}  # track id -> (alert, wall time it arrived)
        self.keep_lost_s = keep_lost_s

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
            sensors = sensors if len(sensors) <= 28 else sensors[:25] + "..."
            state = {"new": "NEW *", "update": "tracking", "lost": "lost"}[a.event]
            if a.degraded:
                state += f" (degraded: {','.join(a.degraded)})"
            out.append(f"{a.track_id:>5} {a.label:<10} {a.confidence:5.2f} {pos:>24} {speed:>6} {sensors:<28} "
                       f"{age_s:5.1f}s {state}")
        return out


# -- the command -----------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--site", default=os.environ.get("UAVFUSE_SITE"), help="site TOML (env UAVFUSE_SITE)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/HOST:7447 (default: the site's bus.connect)")
    p.add_argument("--site-name", default=os.environ.get("UAVFUSE_SITE_NAME"),
                   help="site name when no --site file is given")
    p.add_argument("--json", action="store_true", help="one JSON object per line (default when piped)")
    p.add_argument("--label", action="append", choices=[*CLASSES, "unknown"], default=None,
                   help="show only this label (repeatable); airplane tracks alert only when their label "
                        "changes unless the site's fusion.alerts.track_only_labels says otherwise")
    p.add_argument("--min-confidence", type=float, default=0.0, help="show only alerts at least this confident")
    p.add_argument("--within", default=None, metavar="E,N,R", help="only within R metres (horizontal) of E,N")
    p.add_argument("--polygon", default=None, metavar="\"E,N E,N E,N\"", help="only inside this ENU polygon")
    p.add_argument("--since", default=None, metavar="DURATION", help="replay history first, e.g. 10m")
    p.add_argument("--duration", default=None, metavar="DURATION",
                   help="stop after this long: 90, 30s, 5m, 2h (as --since; scripts, tests)")
    p.add_argument("--no-bell", action="store_true", help="no terminal bell on new tracks")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def _settings_and_site(args):
    """(bus settings, site name) from the arguments, or raise ValueError with the reason."""
    from common.config import BusSettings, ConfigError, load_site

    if args.site:
        try:
            site = load_site(args.site)
        except ConfigError as err:
            raise ValueError(str(err)) from None
        from common.bus import tls_identity_from_env

        settings, name = tls_identity_from_env(site.bus), site.site.name
    elif args.connect and args.site_name:
        settings, name = BusSettings(), args.site_name
    else:
        raise ValueError("give --site FILE, or --connect ENDPOINT with --site-name NAME")
    if args.connect:
        settings = settings.model_copy(update={"connect": list(args.connect)})
    settings = settings.model_copy(update={"connect_timeout_ms": min(settings.connect_timeout_ms, 3000)})
    return settings, name


def _build_filter(args) -> AlertFilter:
    within = None
    if args.within:
        try:
            within = tuple(float(x) for x in args.within.split(","))
        except ValueError:
            within = ()
        if len(within) != 3 or within[2] < 0 or not all(map(math.isfinite, within)):
            raise ValueError(f"--within wants E,N,R in metres, got {args.within!r}")
    poly = parse_polygon(args.polygon) if args.polygon else None
    if not 0 <= args.min_confidence <= 1:
        raise ValueError("--min-confidence must be within 0..1")
    return AlertFilter(frozenset(args.label or ()), args.min_confidence, within, poly)


def run(args: argparse.Namespace) -> int:
    from common.bus import Bus, BusUnavailable, stop_event_on_signals

    setup_logging(args.log_level)
    err = sys.stderr
    try:
        settings, site_name = _settings_and_site(args)
        flt = _build_filter(args)
        since_s = parse_duration_s(args.since) if args.since else None
        if args.duration is not None:
            args.duration = parse_duration_s(args.duration)
    except ValueError as e:
        print(f"uavfuse alerts: {e}", file=err)
        return exitcodes.BAD_CONFIG
    as_json = args.json or not sys.stdout.isatty()
    stop = stop_event_on_signals()
    rejects = RejectCounter(log)
    try:
        bus = Bus(settings).open()
    except BusUnavailable:
        print(f"uavfuse alerts: cannot reach the Zenoh router at {', '.join(settings.connect)} "
              "(is `uavfuse router` running there?)", file=err)
        return exitcodes.BUS_UNAVAILABLE
    try:
        return _watch(bus, site_name, flt, since_s, as_json, args, stop, rejects)
    finally:
        bus.close()


def _decode_alert(payload: bytes, source: str, rejects: RejectCounter) -> Alert | None:
    try:
        return decode(payload, Alert)
    except WireError as e:
        rejects.reject(e.reason, str(e), source)
        return None


def _history_alerts(payload: bytes, source: str, rejects: RejectCounter) -> list[Alert]:
    """A history reply: one encoded ``Alert``, or a msgpack array of encoded ``Alert`` payloads."""
    import msgpack

    try:
        return [decode(payload, Alert, max_bytes=64 << 20)]
    except WireError as first:
        try:
            items = msgpack.unpackb(payload, raw=False)
        except Exception:
            items = None
        if not isinstance(items, list) or not all(isinstance(x, bytes) for x in items):
            rejects.reject(first.reason, str(first), source)
            return []
    return [a for a in (_decode_alert(x, source, rejects) for x in items) if a is not None]


STARTUP_PRESENCE_S = 2.0  # how long start-up waits to learn whether the fusion service is up


def _fusion_up_at_start(bus, presence, service_key: str, wait_s: float = STARTUP_PRESENCE_S) -> bool:
    """Whether fusion's token is up, from the liveliness subscriber's history or a query.

    A liveliness query right after declaring the subscribers can come back empty although the
    token is there (seen with zenoh 1.10.2: every start said "not alive", then "is back"), so
    either answer counts, and only ``wait_s`` without one means not alive.
    """
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        ev = presence.get(0.1)
        if ev is not None and ev.alive:
            return True
        if bus.alive(service_key, timeout_s=0.3):
            return True
    return False


def _link_state(bus, fusion_alive: bool) -> str:
    """The table's status word: the router link first (no router: fusion's state is unknown)."""
    if not bus.routers():
        return "ROUTER UNREACHABLE (reconnecting)"
    return "fusion alive" if fusion_alive else "FUSION SERVICE NOT ALIVE"


def _watch(bus, site_name, flt, since_s, as_json, args, stop, rejects) -> int:
    out, err = sys.stdout, sys.stderr
    service_key = keys.fusion(site_name, "service")
    alerts_key = keys.fusion(site_name, "alerts")
    inbox = bus.subscribe(alerts_key)  # first: nothing published from now on can be missed
    presence = bus.watch_presence(service_key)
    fusion_alive = _fusion_up_at_start(bus, presence, service_key)
    if not fusion_alive:
        print(f"uavfuse alerts: the fusion service of site {site_name!r} is not alive (no token at {service_key}); "
              "waiting for it", file=err)
    merger = AlertMerger(replaying=since_s is not None)
    table = AlertTable()
    deadline = None if args.duration is None else time.monotonic() + args.duration

    def show(alerts: list[Alert]) -> None:
        for a in alerts:
            if not flt(a):
                continue
            if as_json:
                out.write(alert_json(a) + "\n")
            else:
                if a.event == "new" and not args.no_bell:
                    out.write(BELL)
                table.update(a, time.monotonic())
        if as_json and alerts:
            out.flush()

    if since_s is not None:
        now_ns = time.time_ns()
        selector = f"{keys.fusion(site_name, 'history')}?since_ns={now_ns - int(since_s * 1e9)}"
        replies = bus.query(selector, timeout_s=5.0)
        if not replies and fusion_alive:
            print("uavfuse alerts: the history query got no reply; showing live alerts only", file=err)
        hist = [a for r in replies for a in _history_alerts(r.payload, r.key, rejects)]
        # live alerts that arrived while the query ran are in the inbox: buffer them first
        for r in inbox.drain():
            a = _decode_alert(r.payload, r.key, rejects)
            if a is not None:
                merger.live(a)
        show(merger.history(hist))
    last_draw = 0.0
    while not stop.is_set():
        if deadline is not None and time.monotonic() >= deadline:
            break
        item = inbox.get(0.2)
        batch = [] if item is None else [item, *inbox.drain()]
        for r in batch:
            a = _decode_alert(r.payload, r.key, rejects)
            if a is not None:
                show(merger.live(a))
        for ev in presence.drain():
            if ev.alive != fusion_alive:
                fusion_alive = ev.alive
                if ev.alive:
                    print("uavfuse alerts: fusion service is back", file=err)
                elif not bus.routers():
                    print(f"uavfuse alerts: lost the Zenoh router at {', '.join(bus.settings.connect)} "
                          "(reconnecting; is `uavfuse router` running there?)", file=err)
                else:
                    print("uavfuse alerts: fusion service went away (no token)", file=err)
        if not as_json and time.monotonic() - last_draw > 0.5:
            last_draw = time.monotonic()
            status = _link_state(bus, fusion_alive)
            lines = table.lines(time.monotonic())
            out.write("\x1b[H\x1b[J" + f"uavfuse alerts  site={site_name}  {status}  "
                      f"rejected={rejects.total}\n" + "\n".join(lines) + "\n")
            out.flush()
    if rejects.total:
        log.warning("rejected alerts %s", kv(**rejects.as_dict()))
    return exitcodes.OK
