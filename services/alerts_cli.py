"""``uavfuse alerts``: watch the fusion service's alerts live.

On a terminal the alerts are a table redrawn in place (one row per track: id, label,
confidence, position, speed, severity, zones, sensors, age, state; severities in colour on
a TTY only, never with ``NO_COLOR``), with a visible ``NEW`` flag and a terminal bell when a
track first appears; with ``--json`` or when stdout is piped, one JSON object per alert per
line. Filters (:mod:`services.alerts_view`): ``--label`` (repeatable), ``--min-confidence``,
``--within E,N,R`` (horizontal radius around an ENU point, metres), ``--polygon
"E,N E,N E,N ..."`` (ENU metres), ``--zone NAME`` (repeatable) and ``--severity LEVEL`` (at
least). Alerts without a 3D position (single-camera rays) never pass a region filter.
``uavfuse alerts ack ALERT_ID --by NAME`` acknowledges an alert (:mod:`services.alerts_ack`).

``--since 10m`` replays the fusion history first and then goes live with no gap and no
duplicate: subscribe first and buffer, query the history queryable
(``since_ns``/``until_ns``/``label`` parameters), emit the history, then the buffered live
alerts, skipping every ``alert_id`` already shown (:class:`AlertMerger`).

Exit codes: 0 on Ctrl-C/SIGTERM, 2 bad arguments or config, 3 router unreachable.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import time

from common import exitcodes, keys
from common.codec import WireError, decode
from common.logs import RejectCounter, kv, setup_logging
from common.messages import CLASSES, SEVERITIES, Alert
from services.alerts_view import AlertFilter, AlertMerger, AlertTable, alert_json, parse_duration_s, parse_polygon

__all__ = ["AlertFilter", "AlertMerger", "AlertTable", "add_arguments", "parse_duration_s", "parse_polygon", "run"]

log = logging.getLogger("uavfuse.alerts")
BELL = "\a"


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
    p.add_argument("--zone", action="append", default=None, metavar="NAME",
                   help="only alerts about or inside this zone (repeatable; the site's [[zones]])")
    p.add_argument("--severity", default=None, choices=SEVERITIES, help="only alerts of at least this severity")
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
    return AlertFilter(frozenset(args.label or ()), args.min_confidence, within, poly, frozenset(args.zone or ()),
                       args.severity)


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
    table = AlertTable(colour=not as_json and sys.stdout.isatty() and not os.environ.get("NO_COLOR"))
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
