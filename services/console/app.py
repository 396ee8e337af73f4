"""The console's HTTP routes and WebSocket, as a Starlette application.

Routes: ``/login`` (form; throttled), ``/logout``, ``/`` (the page), ``/static/*`` (the
page's own files), ``/api/session``, ``/api/site`` (map layers), ``/api/history`` (alerts and
stored track lists from the fusion history), ``/api/track/{id}``, ``/api/ack`` (operators; CSRF token), ``/ws`` (the
live feed), ``/healthz``. Every route but ``/login``, ``/healthz`` and ``/static`` needs a
session, except that a loopback client addressing the console by a loopback host name gets
the ``--loopback-role`` (none, viewer or operator) when the console itself listens on
loopback only (:meth:`Gate.session`). State-changing requests need the session's CSRF token
in ``X-CSRF-Token`` and, when the browser sends one, an ``Origin`` equal to the console's own.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import math
import secrets
import time
import urllib.parse
from pathlib import Path

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    JSONResponse,
    PlainTextResponse,
    RedirectResponse,
    Response,
)
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket

from common.logs import RejectCounter, kv
from services.console.ack import AckRefused
from services.console.auth import LoginThrottle, Session, SessionStore, verify_password
from services.console.headers import SecurityHeaders

__all__ = ["COOKIE", "Gate", "build_app"]

log = logging.getLogger("uavfuse.console")
STATIC = Path(__file__).resolve().parent / "static"
COOKIE = "uavfuse_session"
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "[::1]")
MAX_NOTE_CHARS = 500
HISTORY_TRACK_LISTS = 1200  # track lists in one history answer at most (the step grows with the span)


def is_loopback(addr: str | None) -> bool:
    try:
        return addr is not None and ipaddress.ip_address(addr).is_loopback
    except ValueError:
        return False


def host_name(host_header: str) -> str:
    """``Host`` header without its port (``[::1]:8080`` -> ``[::1]``)."""
    if host_header.startswith("["):
        return host_header.split("]", 1)[0] + "]"
    return host_header.rsplit(":", 1)[0]


class Gate:
    """Who is asking: a session from the cookie, or the loopback role, or nobody."""

    def __init__(self, accounts: dict, sessions: SessionStore, loopback_role: str | None, listen_loopback: bool,
                 tls: bool):
        self.accounts, self.sessions, self.tls = accounts, sessions, tls
        self.loopback_role = loopback_role if listen_loopback else None
        self._anon = Session("anon", "loopback", loopback_role or "viewer", secrets.token_urlsafe(32), 0.0, 0.0)
        self.throttle = LoginThrottle()
        self.failed_logins = 0
        self.denied = RejectCounter(log)

    def session(self, conn) -> Session | None:
        s = self.sessions.get(conn.cookies.get(COOKIE))
        if s is not None:
            return s
        if self.loopback_role and conn.client and is_loopback(conn.client.host) and host_name(conn.headers.get("host", "")) in LOOPBACK_HOSTS:
            return self._anon
        return None

    @staticmethod
    def same_origin(conn) -> bool:
        origin = conn.headers.get("origin")
        if origin is None:
            return True
        scheme = "https" if conn.url.scheme in ("https", "wss") else "http"
        return origin == f"{scheme}://{conn.headers.get('host', '')}"

    def action_allowed(self, request: Request, s: Session | None) -> Response | None:
        """None when a state-changing request may go on; else the refusal to send."""
        if s is None:
            return JSONResponse({"error": "login required"}, 401)
        if not self.same_origin(request):
            self.denied.reject("cross_origin", request.headers.get("origin", ""), request.url.path)
            return JSONResponse({"error": "cross-origin request refused"}, 403)
        sent = request.headers.get("x-csrf-token", "")
        if not secrets.compare_digest(sent.encode(), s.csrf.encode()):
            self.denied.reject("csrf", "missing or wrong X-CSRF-Token", request.url.path)
            return JSONResponse({"error": "missing or wrong CSRF token"}, 403)
        return None


def build_app(*, gate: Gate, state, hub, bridge, plan: dict, acker=None, notifier=None, tiles=None) -> Starlette:
    """The application; ``acker(alert_id, by, note) -> dict`` acknowledges (None: not available);
    ``notifier`` (:class:`common.sd_notify.Notifier`) hears READY at start and a watchdog ping a second;
    ``tiles`` (:class:`services.console.tiles.TileProxy`) serves ``/tiles/z/x/y`` (None: 404)."""

    def need(conn) -> Session | None:
        return gate.session(conn)

    async def page(request: Request):
        if need(request) is None:
            return RedirectResponse("/login", 303)
        return FileResponse(STATIC / "index.html")

    async def login_page(request: Request):
        return FileResponse(STATIC / "login.html")

    async def login(request: Request):
        addr = request.client.host if request.client else "?"
        if not gate.same_origin(request):
            return PlainTextResponse("cross-origin login refused", 403)
        if gate.throttle.blocked(addr):
            gate.denied.reject("login_throttled", "too many failed logins", addr)
            return PlainTextResponse("too many failed logins; wait a minute", 429)
        body = await request.body()
        if len(body) > 4096:
            return PlainTextResponse("login form too large", 413)
        form = urllib.parse.parse_qs(body.decode("utf-8", "replace"), max_num_fields=8)  # urlencoded, no multipart
        user, password = form.get("user", [""])[0][:64], form.get("password", [""])[0][:256]
        acct = gate.accounts.get(user)
        ok = await asyncio.to_thread(verify_password, password, acct.password_hash if acct else None)
        if not ok:
            gate.throttle.failed(addr)
            gate.failed_logins += 1
            gate.denied.reject("login_failed", f"user {user!r}", addr)
            return RedirectResponse("/login?failed=1", 303)
        s = gate.sessions.create(acct.name, acct.role)
        log.info("login %s", kv(user=acct.name, role=acct.role, addr=addr))
        resp = RedirectResponse("/", 303)
        resp.set_cookie(COOKIE, s.token, max_age=int(gate.sessions.ttl_s), httponly=True, samesite="strict",
                        secure=gate.tls, path="/")
        return resp

    async def logout(request: Request):
        s = need(request)
        refused = gate.action_allowed(request, s)
        if refused is not None:
            return refused
        gate.sessions.drop(request.cookies.get(COOKIE))
        resp = JSONResponse({"ok": True})
        resp.delete_cookie(COOKIE, path="/")
        return resp

    async def session_info(request: Request):
        s = need(request)
        if s is None:
            return JSONResponse({"error": "login required"}, 401)
        return JSONResponse({"user": s.user, "role": s.role, "csrf": s.csrf, "can_ack": s.can_ack,
                             "ack_available": acker is not None})

    async def site(request: Request):
        if need(request) is None:
            return JSONResponse({"error": "login required"}, 401)
        return JSONResponse(plan)

    async def tile(request: Request):
        if need(request) is None:
            return JSONResponse({"error": "login required"}, 401)
        if tiles is None:
            return JSONResponse({"error": "this site has no [console] tile_url"}, 404)
        p = request.path_params
        try:
            got = await asyncio.to_thread(tiles.get, p["z"], p["x"], p["y"])
        except ValueError as err:
            return JSONResponse({"error": str(err)}, 400)
        if got is None:
            return JSONResponse({"error": "the tile server did not answer with a tile"}, 502)
        return Response(got[0], media_type=got[1], headers={"Cache-Control": "private, max-age=3600"})

    async def history(request: Request):
        if need(request) is None:
            return JSONResponse({"error": "login required"}, 401)
        try:
            since_s = min(float(request.query_params.get("since_s", "3600")), 7 * 86400)
        except ValueError:
            since_s = math.nan
        if not since_s > 0:  # NaN, zero or negative
            return JSONResponse({"error": "since_s must be a positive number of seconds"}, 400)
        now_ns = time.time_ns()
        since_ns = now_ns - int(since_s * 1e9)
        try:
            alerts = await asyncio.to_thread(bridge.history, since_ns)
        except TimeoutError as err:
            return JSONResponse({"error": str(err)}, 504)
        step_s = max(1.0, since_s / HISTORY_TRACK_LISTS)  # the replay's resolution: at most that many lists
        try:
            lists, lists_error = await asyncio.to_thread(bridge.track_history, since_ns, now_ns, int(step_s * 1e9)), None
        except TimeoutError as err:  # alerts alone still place the alerted tracks; the page says so
            lists, lists_error = None, str(err)
        body = {"now_ns": now_ns, "alerts": alerts, "track_lists": lists, "track_step_s": step_s,
                "track_lists_error": lists_error}
        # tens of MB for hours of a busy site: encoded off the loop that serves the live pages
        return Response(await asyncio.to_thread(json.dumps, body), media_type="application/json")

    async def track(request: Request):
        if need(request) is None:
            return JSONResponse({"error": "login required"}, 401)
        try:
            tid = int(request.path_params["track_id"])
        except ValueError:
            return JSONResponse({"error": "bad track id"}, 400)
        d = state.track_detail(tid)
        return JSONResponse(d) if d is not None else JSONResponse({"error": "no such track"}, 404)

    async def ack(request: Request):
        s = need(request)
        refused = gate.action_allowed(request, s)
        if refused is not None:
            return refused
        if not s.can_ack:
            gate.denied.reject("role", f"{s.user} ({s.role}) tried to acknowledge", request.url.path)
            return JSONResponse({"error": "only operators acknowledge"}, 403)
        try:
            body = await request.json()
            alert_id, note = int(body["alert_id"]), str(body.get("note", ""))[:MAX_NOTE_CHARS]
        except (ValueError, KeyError, TypeError):
            return JSONResponse({"error": "want JSON {alert_id: int, note: str}"}, 400)
        if acker is None:
            return JSONResponse({"error": "acknowledgement is not available on this site's fusion service"}, 501)
        try:
            result = await asyncio.to_thread(acker, alert_id, s.user, note)
        except AckRefused as err:
            return JSONResponse({"error": str(err)}, 409)
        except TimeoutError as err:
            return JSONResponse({"error": str(err)}, 504)
        state.on_ack(alert_id, result)
        hub.broadcast({"type": "ack", "alert_id": alert_id, "ack": result})
        return JSONResponse({"ok": True, "ack": result})

    async def healthz(request: Request):
        return PlainTextResponse("ok")

    async def ws_endpoint(ws: WebSocket):
        s = need(ws)
        if s is None or not gate.same_origin(ws):
            gate.denied.reject("ws_refused", "no session" if s is None else "cross-origin", ws.headers.get("origin", ""))
            await ws.close(code=4401)
            return
        await ws.accept()
        await hub.serve(ws, s, {"type": "hello", "user": s.user, "role": s.role, "site": plan["site"]})

    @contextlib.asynccontextmanager
    async def lifespan(_app):
        loop = asyncio.get_running_loop()
        bridge.start(loop)
        tasks = [asyncio.create_task(bridge.pump(), name="pump"), asyncio.create_task(_expire(), name="expire")]
        if notifier is not None:
            notifier.ready(f"console up site={plan['site']}")
        try:
            yield
        finally:
            for t in tasks:
                t.cancel()
            bridge.stop()

    async def _expire():
        while True:
            await asyncio.sleep(1.0)
            if notifier is not None:
                notifier.ping()  # a stuck loop stops pinging: systemd restarts the console
            now_ns = time.time_ns()
            lost, gone = state.expire(now_ns)
            if lost:
                hub.broadcast({"type": "tracks", "now_ns": now_ns, "tracks": lost})
            if gone:
                hub.broadcast({"type": "gone", "ids": gone})

    routes = [
        Route("/", page), Route("/login", login_page, methods=["GET"]), Route("/login", login, methods=["POST"]),
        Route("/logout", logout, methods=["POST"]), Route("/healthz", healthz),
        Route("/api/session", session_info), Route("/api/site", site), Route("/api/history", history),
        Route("/api/track/{track_id}", track), Route("/tiles/{z:int}/{x:int}/{y:int}", tile), Route("/api/ack", ack, methods=["POST"]),
        WebSocketRoute("/ws", ws_endpoint), Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, lifespan=lifespan)
    return SecurityHeaders(app, tls=gate.tls)
