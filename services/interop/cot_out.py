"""``uavfuse cot``: the site's fused tracks and alerts as Cursor-on-Target XML to TAK endpoints.

Subscribes to fusion's ``TrackList`` and ``Alert`` keys; each confirmed 3D track becomes a
CoT event (:mod:`services.interop.cot`) at most ``--track-rate`` times a second (default 1 Hz:
TAK clients redraw a marker per event; fusion's 10 Hz would only load the link), its
``lost`` once more with ``stale`` = now; each alert of ``--alert-events`` one event. Sent to
every ``--tak`` endpoint (:mod:`services.interop.tak_link`: UDP unicast/multicast, TCP, TLS),
none of which can block this loop or fusion. Status queryable
``uavfuse/<site>/interop/cot/status``; ``--metrics-port``; stops within 2 s of SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from collections import Counter

import numpy as np

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.codec import WireError, decode, fast_decoder
from common.geodesy import enu2geodetic
from common.logs import RejectCounter, kv
from common.messages import ALERT_EVENTS, Alert, TrackList
from services.common_args import add_service_arguments, exit_now, load_site_or_exit
from services.interop.cot import alert_event, track_event
from services.interop.tak_link import make_sender, parse_tak_endpoint

log = logging.getLogger("uavfuse.cot")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--tak", action="append", default=None, metavar="URL",
                   help="TAK endpoint udp://HOST:PORT (multicast groups too), tcp://HOST:PORT or tls://HOST:PORT "
                        "(repeatable; env UAVFUSE_TAK, comma-separated)")
    p.add_argument("--multicast-if", default=None, metavar="IPV4", help="interface address for multicast")
    p.add_argument("--tak-ca", default=None, help="tls://: the TAK server's CA file")
    p.add_argument("--tak-cert", default=None, help="tls://: this client's certificate (PEM)")
    p.add_argument("--tak-key", default=None, help="tls://: its private key (PEM)")
    p.add_argument("--track-rate", type=float, default=1.0, metavar="HZ", help="events per track per second (1)")
    p.add_argument("--stale", type=float, default=5.0, metavar="S", help="track markers go stale after S s (5)")
    p.add_argument("--alert-stale", type=float, default=60.0, metavar="S", help="alert markers stale after S s (60)")
    p.add_argument("--alert-events", default=",".join(e for e in ALERT_EVENTS if e not in ("update", "ack")),
                   metavar="E,E", help="alert events sent (default: all but update and ack)")


class CotBridge:
    """Tracks and alerts -> CoT events, rate-limited per track; counters for the status."""

    def __init__(self, site, track_rate_hz: float, stale_s: float, alert_stale_s: float, alert_events: set[str]):
        self.site, self.name = site, site.site.name
        self.min_gap_ns = int(1e9 / track_rate_hz) if track_rate_hz > 0 else 0
        self.stale_s, self.alert_stale_s, self.alert_events = stale_s, alert_stale_s, alert_events
        self.last_sent: dict[int, int] = {}
        self.counts = Counter()
        self._decode_tracks = fast_decoder(TrackList, 16 << 20)
        self.rejects = RejectCounter(log)

    def on_tracks(self, payload: bytes, now_ns: int) -> list[bytes]:
        try:
            tl = self._decode_tracks(payload)  # msgspec view: ~4x pydantic's speed, same checks
        except WireError as e:
            self.rejects.reject(e.reason, str(e), "tracks")
            return []
        due, lost = [], []
        for t in tl.tracks:
            if t.p_enu_m is None:
                continue
            if t.state == "lost" and t.track_id in self.last_sent:
                lost.append(t)
            elif t.state == "confirmed" and now_ns - self.last_sent.get(t.track_id, -1 << 62) >= self.min_gap_ns:
                due.append(t)
        todo = due + lost
        if not todo:
            return []
        o = self.site.site.origin
        lla = np.atleast_2d(enu2geodetic(np.array([t.p_enu_m for t in todo]), o.lat_deg, o.lon_deg, o.alt_m))
        out = []
        for t, (lat, lon, alt) in zip(todo, lla.tolist()):
            is_lost = t.state == "lost"
            out.append(track_event(t, self.name, lat, lon, alt, now_ns, self.stale_s, lost=is_lost).encode())
            if is_lost:
                self.last_sent.pop(t.track_id, None)
            else:
                self.last_sent[t.track_id] = now_ns
        self.counts["track_events"] += len(due)
        self.counts["lost_events"] += len(lost)
        return out

    def on_alert(self, payload: bytes, now_ns: int) -> list[bytes]:
        try:
            a = decode(payload, Alert)
        except WireError as e:
            self.rejects.reject(e.reason, str(e), "alerts")
            return []
        if a.event not in self.alert_events:
            return []
        ev = alert_event(a, now_ns, self.alert_stale_s)
        if ev is None:
            self.counts["alerts_without_position"] += 1
            return []
        self.counts["alert_events"] += 1
        return [ev.encode()]


def run(args: argparse.Namespace) -> int:
    site = load_site_or_exit(args)
    if site is None:
        return exitcodes.BAD_CONFIG
    urls = args.tak or [u for u in os.environ.get("UAVFUSE_TAK", "").split(",") if u]
    try:
        if not urls:
            raise ValueError("give at least one --tak endpoint")
        endpoints = [parse_tak_endpoint(u) for u in urls]
        senders = [make_sender(ep, args.multicast_if, args.tak_ca, args.tak_cert, args.tak_key) for ep in endpoints]
    except (ValueError, OSError) as e:
        log.error("bad arguments %s", kv(error=e))
        return exitcodes.BAD_CONFIG
    name = site.site.name
    bridge = CotBridge(site, args.track_rate, args.stale, args.alert_stale, set(args.alert_events.split(",")))
    stop = stop_event_on_signals()

    def status(_k="", _p="") -> bytes:
        return json.dumps({"service": "cot", "endpoints": {str(s.ep): {"connected": s.connected, **s.counts}
                                                           for s in senders},
                           "counters": dict(bridge.counts), "rejected": bridge.rejects.as_dict(),
                           "dropped": sum(s.counts.get("dropped", 0) for s in senders)}).encode()
    try:
        with Bus(site.bus) as bus:
            tracks = bus.subscribe_stream(keys.fusion(name, "tracks"), 64, lossless=False)
            alerts = bus.subscribe(keys.fusion(name, "alerts"), capacity=4096)
            bus.serve(keys.interop(name, "cot", "status"), status, name="status")
            if args.metrics_port:
                from services.ops.metrics import start_metrics_endpoint

                start_metrics_endpoint(args.metrics_port, "cot", lambda: json.loads(status()))
            for s in senders:
                s.start()
            bus.declare_presence(keys.interop(name, "cot", "service"))
            log.info("cot up %s", kv(site=name, tak=",".join(map(str, endpoints))))
            while not stop.is_set():
                events = []
                try:
                    for _key, payload, _t in tracks.drain_wait(0.05, 16):
                        events += bridge.on_tracks(payload, time.time_ns())
                    for r in alerts.drain(256):
                        events += bridge.on_alert(r.payload, time.time_ns())
                except Exception as e:  # noqa: BLE001 -- bad data must not stop the bridge
                    bridge.rejects.reject("processing", f"{type(e).__name__}: {e}", "bus")
                if events:
                    for s in senders:
                        s.send(events)
            for s in senders:
                s.stop()
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    log.info("cot stopped %s", kv(**bridge.counts))
    exit_now(exitcodes.OK)  # the interpreter's exit after Zenoh can take seconds
    return exitcodes.OK
