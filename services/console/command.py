"""``uavfuse console``: serve the operator console for one site (and ``console passwd``).

One process: the Zenoh session (:mod:`.bridge`) and the ASGI server (uvicorn, one worker)
share one asyncio loop. ``--listen HOST:PORT`` (default ``127.0.0.1:8080``); listening on
anything but loopback needs ``--accounts FILE`` (no anonymous access outside loopback).
HTTPS with ``--https-cert/--https-key`` (a certificate from the site CA: ``uavfuse certs issue
--cn console --san DNS:host``). On a TLS bus its Zenoh identity is ``operator`` (the router's
access control lets only that identity put acknowledgements; it reads like ``alerts``, so agent
presence and agent status are not visible to it there and sensor health comes from the fusion
status). Stops within 2 s of SIGTERM/SIGINT.

Exit codes: 0 stopped by a signal; 2 bad site file, accounts file or arguments; 3 the Zenoh
router could not be reached, or the listen address is taken.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import json
import logging
import os
import signal
import socket
import time

from common import exitcodes
from common.logs import kv
from services.common_args import add_service_arguments, check_identity, exit_now, load_site_or_exit

__all__ = ["add_arguments", "parse_listen", "run"]

log = logging.getLogger("uavfuse.console")


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT``) -> (host, port); ValueError otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--listen wants HOST:PORT, got {text!r}")
    host = host.strip("[]") or "127.0.0.1"
    return host, int(port)


def listen_is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--listen", default=os.environ.get("UAVFUSE_CONSOLE_LISTEN", "127.0.0.1:8080"), metavar="HOST:PORT",
                   help="HTTP(S) address (default 127.0.0.1:8080; env UAVFUSE_CONSOLE_LISTEN)")
    p.add_argument("--accounts", default=os.environ.get("UAVFUSE_CONSOLE_ACCOUNTS"), metavar="FILE",
                   help="operator accounts (uavfuse console passwd); required unless listening on loopback")
    p.add_argument("--loopback-role", default="viewer", choices=["none", "viewer", "operator"],
                   help="role of a browser on this host without a login, when listening on loopback (default viewer)")
    p.add_argument("--session-ttl", type=float, default=8 * 3600, metavar="S", help="session lifetime, seconds")
    p.add_argument("--session-idle", type=float, default=1800, metavar="S", help="idle timeout, seconds")
    p.add_argument("--https-cert", default=None, metavar="FILE", help="serve HTTPS with this certificate")
    p.add_argument("--https-key", default=None, metavar="FILE", help="its private key")
    p.add_argument("--trail-s", type=float, default=30.0, help="trail length on the map, seconds")


def _bind(host: str, port: int) -> socket.socket:
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(fam, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def run(args: argparse.Namespace) -> int:
    site = load_site_or_exit(args)
    from services.ops.acl import OPERATOR_CN

    # on a TLS bus the console is the operator identity: the ACL lets only it put on fusion/ack
    if site is None or not check_identity(site, OPERATOR_CN):
        return exitcodes.BAD_CONFIG
    from services.console.auth import AccountsError, SessionStore, load_accounts

    try:
        host, port = parse_listen(args.listen)
        if bool(args.https_cert) != bool(args.https_key):
            raise ValueError("give both --https-cert and --https-key, or neither")
        loopback = listen_is_loopback(host)
        if not loopback and not args.accounts:
            raise ValueError(f"listening on {host} (not loopback) needs --accounts FILE: no anonymous access "
                             "outside loopback (uavfuse console passwd --accounts FILE --user NAME)")
        accounts = load_accounts(args.accounts) if args.accounts else {}
    except (ValueError, AccountsError) as err:
        log.error("bad arguments %s", kv(error=err))
        return exitcodes.BAD_CONFIG
    try:
        sock = _bind(host, port)
    except OSError as err:
        log.error("cannot listen %s", kv(address=args.listen, error=err.strerror or err,
                                         check="another console or program on that port?"))
        return exitcodes.BUS_UNAVAILABLE
    from common.bus import Bus, BusUnavailable

    try:
        with Bus(site.bus) as bus:
            rc = _serve(args, site, bus, sock, accounts, loopback, SessionStore(args.session_ttl, args.session_idle))
        log.info("console stopped %s", kv(rc=rc))
        exit_now(rc)
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    finally:
        sock.close()


def _server_class():
    import uvicorn

    class _Server(uvicorn.Server):
        """uvicorn's server, except that a SIGTERM/SIGINT stop exits 0 like every uavfuse service
        (uvicorn re-raises the signal after its graceful shutdown)."""

        def handle_exit(self, sig, frame) -> None:
            if self.should_exit and sig == signal.SIGINT:
                self.force_exit = True
            self.should_exit = True

    return _Server


def _serve(args, site, bus, sock, accounts, loopback: bool, sessions) -> int:
    import uvicorn

    _Server = _server_class()

    from common.sd_notify import Notifier
    from common.sensors import build_cameras
    from services.console.ack import make_acker
    from services.console.app import Gate, build_app
    from services.console.bridge import Bridge
    from services.console.crops import CropStore
    from services.console.hub import Hub
    from services.console.site_plan import site_plan
    from services.console.state import ConsoleState

    name = site.site.name
    state = ConsoleState(trail_s=args.trail_s, crops=CropStore(build_cameras(site)))
    hub = Hub(lambda: state.snapshot(time.time_ns()))
    sensors = [(c.rooftop, "camera", c.id) for c in site.cameras] + [(r.rooftop, "radar", r.id) for r in site.all_radars]
    bridge = Bridge(bus, name, sensors, state, hub)
    role = None if args.loopback_role == "none" else args.loopback_role
    tls = bool(args.https_cert)
    gate = Gate(accounts, sessions, role, loopback, tls)
    tiles = None
    if site.console.tile_url:
        from services.console.tiles import TileProxy

        tiles = TileProxy(site.console.tile_url, site.console.tile_max_zoom)
    app = build_app(gate=gate, state=state, hub=hub, bridge=bridge, plan=site_plan(site), acker=make_acker(bus, name),
                    notifier=Notifier(), tiles=tiles)
    if args.metrics_port:
        from services.ops.metrics import start_metrics_endpoint

        def status() -> dict:
            q = bridge.queue
            return {"clients": len(hub.clients), "tracks": len(state.tracks), "sessions": len(sessions),
                    "counters": {"connections": hub.connections, "ws_messages": hub.sent, "resyncs": hub.resyncs,
                                 "received": q.pushed if q else 0, "alerts": state.counts["alerts"],
                                 "track_lists": state.counts["track_lists"], "failed_logins": gate.failed_logins,
                                 "snapshots_replaced": q.replaced if q else 0,
                                 "snapshot_slots_full": q.slots_full if q else 0},
                    "dropped": q.dropped if q else 0,
                    "rejected": {**bridge.rejects.as_dict(), **gate.denied.as_dict()},
                    "fusion_alive": bool(state.health.get("fusion_alive")),
                    "router_connected": bool(state.health.get("router_connected")),
                    "alert_to_pages_ms": bridge.latency_histogram(), "page_queue_wait_ms": hub.queue_wait.as_status()}

        start_metrics_endpoint(args.metrics_port, "console", status)
    config = uvicorn.Config(app, log_level="warning", access_log=False, timeout_graceful_shutdown=0.5,
                            ssl_certfile=args.https_cert, ssl_keyfile=args.https_key, ws_ping_interval=10,
                            ws_ping_timeout=10, lifespan="on", server_header=False,
                            ws_per_message_deflate=False)  # compression only costs CPU here: it doubled the page delay
    server = _Server(config)
    scheme = "https" if tls else "http"
    h, p = sock.getsockname()[:2]
    url = f"{scheme}://{'localhost' if loopback else h}:{p}/"
    log.info("console up %s", kv(site=name, url=url, accounts=len(accounts), loopback_role=args.loopback_role))
    print(json.dumps({"console_url": url}), flush=True)
    asyncio.run(server.serve(sockets=[sock]))
    log.info("console server stopped %s", kv(connections=hub.connections))
    return exitcodes.OK
