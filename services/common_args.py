"""Arguments and start-up shared by every long-running service."""

from __future__ import annotations

import argparse
import logging

from common.config import ConfigError, SiteConfig, load_site
from common.logs import setup_logging

__all__ = ["add_service_arguments", "load_site_or_exit", "apply_bus_overrides"]


def add_service_arguments(p: argparse.ArgumentParser, site_required: bool = True) -> None:
    p.add_argument("--site", required=site_required, help="site configuration TOML (env UAVFUSE_SITE)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="override the bus endpoints, e.g. tcp/127.0.0.1:7447 (repeatable)")


def load_site_or_exit(args: argparse.Namespace) -> SiteConfig | None:
    """Set up logging and load the site; logs every problem and returns None on error."""
    setup_logging(args.log_level)
    try:
        site = load_site(args.site)
    except ConfigError as err:
        logging.getLogger("uavfuse").error("bad config %s", str(err).replace("\n", " |"))
        return None
    return apply_bus_overrides(site, args)


def apply_bus_overrides(site: SiteConfig, args: argparse.Namespace) -> SiteConfig:
    if getattr(args, "connect", None):
        bus = site.bus.model_copy(update={"connect": list(args.connect)})
        site = site.model_copy(update={"bus": bus})
    return site
