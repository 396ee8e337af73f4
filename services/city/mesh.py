"""``uavfuse city router``: a city router, the core or a district's (Zenoh router mode).

The core router listens on ``[city].core_router``; a district router listens on its
``[[districts]].router`` and connects to the core (Zenoh router-to-router: the routers
route between them, so a subscriber on one district's router gets what is published on
another's). Rooftops and shards connect to their district router; the city picture to the
core. A district whose uplink to the core is cut keeps routing locally (its rooftops and
shard stay connected) and Zenoh reconnects the uplink on its own. Stops within 2 s of
SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import logging

from common import exitcodes
from common.bus import BusUnavailable, run_router, stop_event_on_signals
from common.city_config import ConfigError, load_city
from common.logs import kv, setup_logging

log = logging.getLogger("uavfuse.city.router")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--city", required=True, help="city TOML (deploy/sites/city-*.toml)")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--core", action="store_true", help="run the core router")
    who.add_argument("--district", help="run this district's router (peered with the core)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def router_endpoints(city, district: str | None) -> tuple[list[str], list[str]]:
    """(listen, connect) of the core router (``district`` None) or a district's."""
    core = city.config.city.core_router
    if district is None:
        return [core], []
    return [city.district(district).router], [core]


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    try:
        city = load_city(args.city)
        listen, connect = router_endpoints(city, None if args.core else args.district)
    except ConfigError as err:
        log.error("bad config %s", str(err).replace("\n", " |"))
        return exitcodes.BAD_CONFIG
    except StopIteration:
        log.error("bad district %s", kv(district=args.district))
        return exitcodes.BAD_CONFIG
    settings = city.site.bus.model_copy(update={"connect": connect})
    stop = stop_event_on_signals()
    role = "core" if args.core else f"district:{args.district}"
    try:
        run_router(settings, listen, stop, on_ready=lambda zid: log.info("router up %s", kv(
            role=role, zid=zid, listen=",".join(listen), connect=",".join(connect) or "-")))
    except BusUnavailable as err:
        log.error("cannot start router %s", kv(role=role, error=err))
        return exitcodes.BUS_UNAVAILABLE
    log.info("router stopped %s", kv(role=role))
    return exitcodes.OK
