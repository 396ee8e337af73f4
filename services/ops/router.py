"""``uavfuse router``: the site's Zenoh router (the Zenoh library's router mode).

On a secure site (``bus.secure = true``) the router refuses to start (exit 2) without its
access control (``--acl``, from ``uavfuse deploy acl``) or with a plain ``tcp/`` listener:
either would let any client that reaches the port in, silently. ``--insecure`` starts it
anyway, with one warning line per such problem (a lab, never production).
"""

from __future__ import annotations

import argparse
import logging
import os

from common import exitcodes
from common.bus import BusUnavailable, run_router, stop_event_on_signals
from common.config import BusSettings, ConfigError, load_site
from common.logs import kv, setup_logging
from common.sd_notify import Notifier

log = logging.getLogger("uavfuse.router")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--site", default=os.environ.get("UAVFUSE_SITE"), help="site TOML (for TLS and ACL)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (default: the site's bus.connect endpoints)")
    p.add_argument("--acl", help="JSON file with a Zenoh access_control section")
    p.add_argument("--insecure", action="store_true",
                   help="on a secure site, start even without --acl or with plain tcp/ listeners (logged loudly)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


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
    settings = BusSettings()
    if args.site:
        try:
            settings = load_site(args.site).bus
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
    try:
        run_router(settings, listen, stop, access_control=acl,
                   on_ready=lambda zid: (log.info("router up %s", kv(zid=zid, listen=",".join(listen))),
                                         Notifier().ready(f"router up listen={','.join(listen)}")))
    except BusUnavailable as err:
        log.error("cannot start router %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    log.info("router stopped")
    return exitcodes.OK
