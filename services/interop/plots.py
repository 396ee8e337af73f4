"""``uavfuse plots``: a plot-level radar's bridge: its UDP plot reports -> ``RadarDetections`` on Zenoh.

    uavfuse plots --site SITE.toml --radar ID [--listen HOST:PORT] [--connect EP]

A third-party radar (``[[plot_radars]]`` in the site file, common/plot_radar_config.py) sends
one ``uavfuse-plots/1`` JSON report per UDP datagram (services/interop/plots_convert.py); the
bridge publishes each as :class:`RadarDetections` on the radar's own detections key and holds
the radar's liveliness token and status queryable, so fusion's coverage, staleness and
offline logic treat it as one of our radar agents. A bad datagram (not JSON, wrong schema,
another radar's, plots outside the configured coverage) is counted by reason and logged at a
limited rate; the bridge carries on. SIGINT/SIGTERM stop it within 2 s.
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import time

from common import exitcodes, keys
from common.codec import encode
from common.logs import RejectCounter, kv
from common.sd_notify import Notifier
from common.sensors import build_radar_geometry
from services.common_args import add_service_arguments, check_identity, exit_now, load_site_or_exit
from services.interop.plots_convert import MAX_REPORT_BYTES, PlotError, parse_report, to_message
from services.ops.acl import rooftop_identity
from services.ops.agent_health import InputWatch

log = logging.getLogger("uavfuse.plots")
STATUS_EVERY_S = 5.0
DEFAULT_LISTEN = "0.0.0.0:4790"


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (port 0: any free port) -> (host, port); ValueError otherwise."""
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"--listen: want HOST:PORT, got {text!r}")
    return host, int(port)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--radar", required=True, help="plot radar id in the site file ([[plot_radars]])")
    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help=f"UDP address the radar sends its reports to (default {DEFAULT_LISTEN})")


class PlotBridge:
    """Reports in, messages out, with the counters the status queryable shows (no I/O here)."""

    def __init__(self, site_name: str, radar, geometry):
        self.site_name, self.radar, self.geo = site_name, radar, geometry
        self.rejects = RejectCounter(log)
        self.input = InputWatch(1.0 / radar.update_rate_hz)
        self.reports = self.published = self.plots = self.outside = 0
        self._seq = 0
        self.started = time.monotonic()

    def handle(self, payload: bytes, source: str) -> bytes | None:
        """One datagram -> the encoded message to publish, or None (counted) when unusable."""
        self.input.took_input()
        try:
            rep = parse_report(payload, self.radar)
            msg, outside = to_message(rep, self.radar, self.geo, self.site_name, self._seq)
        except PlotError as e:
            self.rejects.reject(e.reason, str(e), source)
            return None
        except ValueError as e:  # a plot the wire schema refuses (e.g. a degenerate covariance)
            self.rejects.reject("invalid", str(e)[:200], source)
            return None
        self._seq += 1
        self.reports += 1
        self.plots += len(msg.detections)
        if outside:
            self.outside += outside
            self.rejects.reject("outside_coverage", f"{outside} plot(s) beyond the configured coverage", source)
        return encode(msg)

    def status(self) -> dict:
        return {"radar_id": self.radar.id, "kind": "plots", "reports": self.reports, "published": self.published,
                "detections": self.plots, "outside_coverage": self.outside, "rejected": self.rejects.as_dict(),
                "uptime_s": round(time.monotonic() - self.started, 1), "input": self.input.status()}


def run(args: argparse.Namespace) -> int:
    from common.bus import Bus, BusUnavailable, stop_event_on_signals

    site = load_site_or_exit(args)
    if site is None:
        return exitcodes.BAD_CONFIG
    try:
        radar = site.plot_radar(args.radar)
        host, port = parse_listen(args.listen)
    except (KeyError, ValueError) as err:
        log.error("bad config %s", kv(error=err))
        return exitcodes.BAD_CONFIG
    if not check_identity(site, rooftop_identity(radar.rooftop)):
        return exitcodes.BAD_CONFIG
    stop = stop_event_on_signals()
    name = site.site.name
    bridge = PlotBridge(name, radar, build_radar_geometry(site, radar))
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((host, port))
        sock.settimeout(0.2)
    except OSError as err:
        log.error("cannot listen %s", kv(listen=args.listen, error=err))
        return exitcodes.BAD_CONFIG
    try:
        with Bus(site.bus) as bus:
            bus.declare_presence(keys.presence(name, radar.rooftop, "radar", radar.id))
            bus.serve(keys.status(name, radar.rooftop, "radar", radar.id),
                      lambda _k, _p: json.dumps(bridge.status()).encode(), name="status")
            pub = bus.publisher(keys.detections(name, radar.rooftop, "radar", radar.id))
            if args.metrics_port:
                from services.ops.metrics import start_metrics_endpoint

                start_metrics_endpoint(args.metrics_port, f"plots-{radar.id}", bridge.status)
            log.info("plot bridge up %s", kv(radar=radar.id, listen=f"udp {host}:{sock.getsockname()[1]}"))
            systemd = Notifier()
            systemd.ready(f"plot bridge up radar={radar.id}")
            last_status = time.monotonic()
            while not stop.is_set():
                systemd.ping()
                try:
                    payload, peer = sock.recvfrom(MAX_REPORT_BYTES + 1)
                except TimeoutError:
                    payload = None
                if payload is not None:
                    out = bridge.handle(payload, f"{peer[0]}:{peer[1]}")
                    if out is not None:
                        pub.put(out)
                        bridge.published += 1
                elif bridge.input.newly_stalled():
                    log.warning("source stalled %s", kv(radar=radar.id, no_reports_s=bridge.input.stall_after_s))
                if time.monotonic() - last_status >= STATUS_EVERY_S:
                    last_status = time.monotonic()
                    log.info("status %s", kv(reports=bridge.reports, published=bridge.published,
                                             rejected=bridge.rejects.total))
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    finally:
        sock.close()
    log.info("plot bridge stopped %s", kv(reports=bridge.reports, published=bridge.published,
                                          rejected=bridge.rejects.total))
    exit_now(exitcodes.OK)
    return exitcodes.OK
