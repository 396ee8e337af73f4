"""``uavfuse router``: the site's Zenoh router (the Zenoh library's router mode).

On a secure site (``bus.secure = true``) the router refuses to start (exit 2) without its
access control (``--acl``, from ``uavfuse deploy acl``) or with a plain ``tcp/`` listener:
either would let any client that reaches the port in, silently. ``--insecure`` starts it
anyway, with one warning line per such problem (a lab, never production).

Refused TLS handshakes and ACL denials are counted from Zenoh's own log
(:mod:`services.ops.router_log`): one warning per reason per 5 s, a ``status`` line when the
counts moved (at most every ``STATUS_EVERY_S``), the status queryable
``uavfuse/<site>/router/status`` (with ``--site``; doctor shows it), and ``--metrics-port`` (Prometheus
``uavfuse_tls_refused_total{key=reason}``, ``uavfuse_acl_denied_total{key=cn:action}``).
"""

from __future__ import annotations

import argparse
import logging
import os

from common import exitcodes
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.config import BusSettings, ConfigError, load_site
from common.logs import kv, setup_logging
from common.sd_notify import Notifier
from services.ops.router_log import RouterLogWatch, capture_router_log

log = logging.getLogger("uavfuse.router")
STATUS_EVERY_S = 30.0  # a status line at most this often, and only when a count moved


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--site", default=os.environ.get("UAVFUSE_SITE"), help="site TOML (for TLS and ACL)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (default: the site's bus.connect endpoints)")
    p.add_argument("--acl", help="JSON file with a Zenoh access_control section")
    p.add_argument("--insecure", action="store_true",
                   help="on a secure site, start even without --acl or with plain tcp/ listeners (logged loudly)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--no-count-denials", action="store_true",
                   help="do not count ACL denials (saves ~25 us of router CPU per message: Zenoh logs every ACL "
                        "check at trace level, the only place a denial shows); refused TLS handshakes are still counted")
    p.add_argument("--metrics-port", type=int, default=None, metavar="PORT",
                   help="serve refused handshakes and ACL denials as Prometheus metrics on PORT (off by default)")


def secure_site_problems(listen: list[str], acl: dict | None) -> list[str]:
    """What a router on a secure site must not run with: plain listeners, no access control."""
    out = []
    plain = [e for e in listen if not e.startswith("tls/")]
    if plain:
        out.append(f"plain (non-TLS) listener {','.join(plain)}")
    if acl is None:
        out.append("no --acl: every client with a site certificate could publish and subscribe anything")
    return out


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    settings, site_name = BusSettings(), None
    if args.site:
        try:
            site = load_site(args.site)
            settings, site_name = site.bus, site.site.name
        except ConfigError as err:
            log.error("bad config %s", str(err).replace("\n", " |"))
            return exitcodes.BAD_CONFIG
    listen = args.listen or settings.connect
    acl = None
    if args.acl:
        import json

        try:
            with open(args.acl) as f:
                acl = json.load(f)
        except (OSError, ValueError) as err:
            log.error("bad acl file %s", kv(path=args.acl, error=err))
            return exitcodes.BAD_CONFIG
    if settings.secure:
        problems = secure_site_problems(listen, acl)
        if problems and not args.insecure:
            log.error("secure site: router refuses to start %s", kv(
                problems="; ".join(problems),
                fix="--acl FILE (uavfuse deploy acl --site ...) and tls/ listeners (UAVFUSE_ROUTER_LISTEN), "
                    "or --insecure for a lab"))
            return exitcodes.BAD_CONFIG
        for p in problems:
            log.warning("router INSECURE on a secure site (--insecure) %s", kv(problem=p))
    stop = stop_event_on_signals()
    if settings.tls is None:
        log.warning("router running OPEN (no TLS, no access control): loopback/demo use only")
    watch = RouterLogWatch()
    capture_router_log(watch, acl=acl is not None and not args.no_count_denials)
    try:
        serve_router(settings, listen, stop, acl, watch, args.metrics_port, site_name)
    except BusUnavailable as err:
        log.error("cannot start router %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    log.info("router stopped")
    return exitcodes.OK


def _is_local_address(host: str) -> bool:
    """True when ``host`` is an address of this machine (binding to it works)."""
    import socket

    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    for family, _, _, _, addr in infos:
        try:
            with socket.socket(family, socket.SOCK_DGRAM) as s:
                s.bind((addr[0], 0))
            return True
        except OSError:
            continue
    return False


def dials_itself(endpoint: str, listen: list[str]) -> bool:
    """``endpoint`` (from the site's ``bus.connect``) reaches one of ``listen`` on this machine.

    A site file's ``connect`` says where clients find the router; the router itself dialling
    it (``tcp/0.0.0.0:7447`` listening, ``tcp/10.0.0.2:7447`` in the site) connects to itself
    every 0.5 s (Zenoh: ``Attempt to establish transport to itself``).
    """
    try:
        proto, addr = endpoint.split("/", 1)
        host, port = addr.split("#", 1)[0].rsplit(":", 1)
    except ValueError:
        return False
    for ep in listen:
        try:
            lproto, laddr = ep.split("/", 1)
            lhost, lport = laddr.split("#", 1)[0].rsplit(":", 1)
        except ValueError:
            continue
        if lproto == proto and lport == port and (lhost.strip("[]") in (host.strip("[]"), "0.0.0.0", "::")
                                                   and _is_local_address(host.strip("[]"))):
            return True
    return False


def serve_router(settings: BusSettings, listen: list[str], stop, acl: dict | None, watch: RouterLogWatch,
                 metrics_port: int | None, site_name: str | None = None) -> None:
    """Run the router session until ``stop``; status lines, metrics and (with a site) the status queryable."""
    import json
    import time

    from common import keys

    peers = [e for e in settings.connect if not dials_itself(e, listen)]
    if peers != list(settings.connect):
        log.info("router does not dial itself %s", kv(skipped=",".join(e for e in settings.connect if e not in peers)))
    settings = settings.model_copy(update={"connect": peers})
    with Bus(settings, mode="router", listen=listen, access_control=acl).open() as bus:
        log.info("router up %s", kv(zid=bus.zid(), listen=",".join(listen), acl="on" if acl else "off"))
        if site_name:
            bus.serve(keys.router(site_name), lambda _k, _p: json.dumps(watch.status()).encode(), name="router-status")
        Notifier().ready(f"router up listen={','.join(listen)}")
        if metrics_port:
            from services.ops.metrics import start_metrics_endpoint

            start_metrics_endpoint(metrics_port, "router", watch.status)
        shown, last = watch.status(), time.monotonic()
        while not stop.wait(0.5):
            now = time.monotonic()
            if now - last >= STATUS_EVERY_S and watch.status() != shown:
                shown, last = watch.status(), now
                log.info("status %s", kv(tls_refused=shown["tls_refused_total"], acl_denied=shown["acl_denied_total"],
                                         tls_reasons=shown["tls_refused"], denials=shown["acl_denied"]))
