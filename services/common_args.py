"""Arguments and start-up shared by every long-running service."""

from __future__ import annotations

import argparse
import logging
import os
import sys

from common.bus import tls_identity_from_env, with_tls_identity
from common.config import ConfigError, SiteConfig, load_site
from common.logs import kv, setup_logging

__all__ = ["add_service_arguments", "apply_bus_overrides", "certificate_cn", "check_identity", "exit_now",
           "load_site_or_exit"]


def add_service_arguments(p: argparse.ArgumentParser, site_required: bool = True) -> None:
    env_site = os.environ.get("UAVFUSE_SITE") or None
    p.add_argument("--site", default=env_site, required=site_required and env_site is None,
                   help="site configuration TOML (default: env UAVFUSE_SITE)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--metrics-port", type=int, default=None, metavar="PORT",
                   help="serve Prometheus metrics on this port (off by default)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="override the bus endpoints, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--tls-cert", default=None, metavar="FILE",
                   help="this process's own TLS certificate (env UAVFUSE_TLS_CERT); the site's [bus.tls] gives the CA")
    p.add_argument("--tls-key", default=None, metavar="FILE", help="its private key (env UAVFUSE_TLS_KEY)")


def load_site_or_exit(args: argparse.Namespace) -> SiteConfig | None:
    """Set up logging and load the site; logs every problem and returns None on error."""
    setup_logging(args.log_level)
    try:
        site = load_site(args.site)
    except ConfigError as err:
        logging.getLogger("uavfuse").error("bad config %s", str(err).replace("\n", " |"))
        return None
    try:
        site = apply_bus_overrides(site, args)
    except ValueError as err:
        logging.getLogger("uavfuse").error("bad bus settings %s", kv(error=err))
        return None
    return site if _check_security(site.bus) else None


def _check_security(bus) -> bool:
    """Secure mode refuses plain endpoints; open mode says so once at start-up."""
    log = logging.getLogger("uavfuse.security")
    plain = [e for e in bus.connect if not e.startswith("tls/")]
    if bus.secure and plain:
        log.error("secure mode (bus.secure = true) refuses non-TLS endpoints %s", kv(endpoints=",".join(plain)))
        return False
    if bus.tls is None:
        log.warning("bus running OPEN (no TLS, no access control): loopback/demo use only; "
                    "production sets bus.secure = true")
    return True


def certificate_cn(path: str) -> str | None:
    """The subject common name of a PEM certificate file, or None when it cannot be read."""
    import ssl

    try:
        subject = ssl._ssl._test_decode_cert(path)["subject"]  # CPython's own PEM decoder; no extra package
    except (AttributeError, KeyError, OSError, ssl.SSLError, ValueError):
        return None
    return next((v for rdn in subject for k, v in rdn if k == "commonName"), None)


def check_identity(site: SiteConfig, expected_cn: str) -> bool:
    """With TLS, this process's certificate must be its role's (``expected_cn``).

    Without its own pair a service would fall back to the site file's ``[bus.tls]`` pair (the
    router's), connect, log that it is up, and receive nothing the access control gives its
    role. Logs why and returns False in that case; True otherwise (or without TLS).
    """
    tls = site.bus.tls
    if tls is None:
        return True
    cn = certificate_cn(tls.certificate)
    if cn is None:
        logging.getLogger("uavfuse.security").warning("cannot read the certificate's CN %s", kv(cert=tls.certificate))
        return True
    if cn != expected_cn:
        logging.getLogger("uavfuse.security").error(
            "wrong TLS identity %s", kv(cert=tls.certificate, cn=cn, expected_cn=expected_cn,
                                        fix="set UAVFUSE_TLS_CERT and UAVFUSE_TLS_KEY (or --tls-cert/--tls-key) to "
                                            f"this process's own pair, CN {expected_cn} (uavfuse certs issue)"))
        return False
    return True


def apply_bus_overrides(site: SiteConfig, args: argparse.Namespace) -> SiteConfig:
    if getattr(args, "connect", None):
        bus = site.bus.model_copy(update={"connect": list(args.connect)})
        site = site.model_copy(update={"bus": bus})
    cert, key = getattr(args, "tls_cert", None), getattr(args, "tls_key", None)
    bus = with_tls_identity(site.bus, cert, key) if (cert or key) else tls_identity_from_env(site.bus)
    if bus is not site.bus:
        site = site.model_copy(update={"bus": bus})
    return site


def exit_now(code: int) -> None:
    """End a stopped service's process at once, its bus closed and everything flushed (logs, stdio).

    After a Zenoh session was open, the interpreter's own exit (zenoh-python's runtime teardown)
    took 0.3-3 s on the loaded 2-core machine (0.1 s without zenoh), past the 2 s SIGTERM budget;
    nothing is left for it to do.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)
