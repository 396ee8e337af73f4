"""The console's access rules tried as an attacker would, against a real console process.

A real router and console (no fusion needed: access is the console's own). Each test is a
request a hostile client could send: no session, a forged cookie, a guessed password, a
foreign Origin, a missing CSRF token, a viewer acting as an operator, a rebound Host name,
an anonymous client on a non-loopback listener, an expired session.
"""

from __future__ import annotations

import asyncio
import http.client
import json
import subprocess
import time
import urllib.parse

import pytest
import websockets

from tests.conftest import (
    ROOT,
    SITES,
    assert_stops_on_sigterm,
    free_port,
    stop_process,
    uavfuse_cmd,
)
from tests.integration.console_support import ENV, add_account, start_console

pytestmark = pytest.mark.slow
SITE = SITES / "demo.toml"


def request(base: str, method: str, path: str, body: bytes | None = None, headers: dict | None = None):
    u = urllib.parse.urlparse(base)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
    c.request(method, path, body=body, headers=headers or {})
    r = c.getresponse()
    data = r.read()
    c.close()
    return r.status, {k.lower(): v for k, v in r.getheaders()}, data


def login(base: str, user: str, password: str, origin: str | None = None):
    body = urllib.parse.urlencode({"user": user, "password": password}).encode()
    h = {"Content-Type": "application/x-www-form-urlencoded", "Origin": origin or base}
    return request(base, "POST", "/login", body, h)


def cookie_of(headers: dict) -> str:
    return headers["set-cookie"].split(";", 1)[0]


@pytest.fixture(scope="module")
def accounts(tmp_path_factory):
    f = tmp_path_factory.mktemp("console") / "accounts"
    add_account(f, "olga", "operator", "operator-password")
    add_account(f, "vic", "viewer", "viewer-password")
    return f


@pytest.fixture(scope="module")
def module_router():
    from tests.conftest import start_router

    port = free_port()
    proc = start_router(port)
    try:
        yield f"tcp/127.0.0.1:{port}"
    finally:
        stop_process(proc)


@pytest.fixture(scope="module")
def console(module_router, accounts, tmp_path_factory):
    log = tmp_path_factory.mktemp("console") / "console.log"
    proc, base = start_console(SITE, module_router, log, "--accounts", str(accounts), "--loopback-role", "none")
    try:
        yield proc, base
    finally:
        stop_process(proc)


def test_no_session_no_access_and_a_forged_cookie_is_nobody(console):
    _, base = console
    st, h, _ = request(base, "GET", "/")
    assert st == 303 and h["location"] == "/login"
    for path in ("/api/site", "/api/session", "/api/history", "/api/track/1"):
        assert request(base, "GET", path)[0] == 401, path
        assert request(base, "GET", path, headers={"Cookie": "uavfuse_session=forged"})[0] == 401, path
    assert request(base, "GET", "/healthz")[0] == 200
    assert request(base, "GET", "/login")[0] == 200


def test_login_sets_a_strict_httponly_cookie_and_headers_are_set(console):
    _, base = console
    st, h, _ = login(base, "vic", "viewer-password")
    assert st == 303 and h["location"] == "/"
    flags = h["set-cookie"].lower()
    assert "httponly" in flags and "samesite=strict" in flags and "path=/" in flags
    st, h, body = request(base, "GET", "/api/session", headers={"Cookie": cookie_of(h)})
    s = json.loads(body)
    assert st == 200 and s["role"] == "viewer" and not s["can_ack"] and len(s["csrf"]) >= 40
    assert "script-src 'self'" in h["content-security-policy"] and "frame-ancestors 'none'" in h[
        "content-security-policy"]
    assert h["x-frame-options"] == "DENY" and h["x-content-type-options"] == "nosniff"
    assert h["referrer-policy"] == "same-origin" and h["cache-control"] == "no-store"
    assert "server" not in h


def test_a_cross_origin_login_is_refused(console):
    _, base = console
    assert login(base, "olga", "operator-password", origin="http://evil.example")[0] == 403


def test_actions_need_the_csrf_token_same_origin_and_the_operator_role(console):
    _, base = console
    _, h, _ = login(base, "vic", "viewer-password")
    viewer = cookie_of(h)
    csrf_v = json.loads(request(base, "GET", "/api/session", headers={"Cookie": viewer})[2])["csrf"]
    _, h, _ = login(base, "olga", "operator-password")
    op = cookie_of(h)
    csrf_o = json.loads(request(base, "GET", "/api/session", headers={"Cookie": op})[2])["csrf"]
    body = json.dumps({"alert_id": 1, "note": "x"}).encode()
    js = {"Content-Type": "application/json"}
    assert request(base, "POST", "/api/ack", body, js)[0] == 401
    assert request(base, "POST", "/api/ack", body, {**js, "Cookie": op})[0] == 403  # no token
    assert request(base, "POST", "/api/ack", body, {**js, "Cookie": op, "X-CSRF-Token": csrf_v})[0] == 403  # another's
    st = request(base, "POST", "/api/ack", body, {**js, "Cookie": op, "X-CSRF-Token": csrf_o,
                                                   "Origin": "http://evil.example"})[0]
    assert st == 403
    st, _, b = request(base, "POST", "/api/ack", body, {**js, "Cookie": viewer, "X-CSRF-Token": csrf_v})
    assert st == 403 and b"only operators" in b
    # the operator with its token passes every check; no fusion runs, so the ack is not confirmed
    st, _, b = request(base, "POST", "/api/ack", body, {**js, "Cookie": op, "X-CSRF-Token": csrf_o, "Origin": base})
    assert st == 504, b
    assert request(base, "POST", "/logout", b"", {"Cookie": op})[0] == 403  # logout is an action too
    assert request(base, "POST", "/logout", b"", {"Cookie": op, "X-CSRF-Token": csrf_o})[0] == 200
    assert request(base, "GET", "/api/session", headers={"Cookie": op})[0] == 401


def test_websocket_needs_a_session_and_the_console_origin(console):
    _, base = console
    _, h, _ = login(base, "vic", "viewer-password")
    cookie = cookie_of(h)
    url = base.replace("http", "ws") + "/ws"

    async def attempt(headers):
        try:
            async with websockets.connect(url, additional_headers=headers, open_timeout=5) as ws:
                return json.loads(await asyncio.wait_for(ws.recv(), 5))["type"]
        except websockets.exceptions.InvalidStatus as e:
            return e.response.status_code
        except websockets.exceptions.ConnectionClosed as e:
            return e.rcvd.code if e.rcvd else "closed"

    assert asyncio.run(attempt({"Origin": base})) in (403, 4401)
    assert asyncio.run(attempt({"Origin": "http://evil.example", "Cookie": cookie})) in (403, 4401)
    assert asyncio.run(attempt({"Origin": base, "Cookie": cookie})) == "hello"


def test_sessions_expire_and_password_guessing_is_throttled(module_router, accounts, tmp_path):
    proc, base = start_console(SITE, module_router, tmp_path / "c.log", "--accounts", str(accounts),
                               "--session-ttl", "2", "--loopback-role", "none")
    try:
        _, h, _ = login(base, "vic", "viewer-password")
        c = cookie_of(h)
        assert request(base, "GET", "/api/site", headers={"Cookie": c})[0] == 200
        time.sleep(2.3)  # --session-ttl 2
        assert request(base, "GET", "/api/site", headers={"Cookie": c})[0] == 401
        for _ in range(5):
            st, h, _ = login(base, "olga", "guess")
            assert st == 303 and h["location"] == "/login?failed=1" and "set-cookie" not in h
        assert login(base, "olga", "operator-password")[0] == 429  # even the right one, for the window
        assert login(base, "nobody", "x")[0] == 429
    finally:
        stop_process(proc)


def test_anonymous_access_only_on_loopback_by_a_loopback_name(module_router, accounts, tmp_path):
    proc, base = start_console(SITE, module_router, tmp_path / "c1.log", "--loopback-role", "viewer")
    try:
        assert request(base, "GET", "/api/session")[0] == 200
        assert request(base, "GET", "/api/session", headers={"Host": "localhost:1"})[0] == 200
        # a page from a rebound DNS name reaching 127.0.0.1 is not a loopback user
        assert request(base, "GET", "/api/session", headers={"Host": "evil.example:80"})[0] == 401
        assert_stops_on_sigterm(proc)
    finally:
        stop_process(proc)
    # listening on every address: no anonymous role at all, even for loopback clients
    proc, base = start_console(SITE, module_router, tmp_path / "c2.log", "--accounts", str(accounts), "--loopback-role",
                               "operator", host="0.0.0.0")
    try:
        assert request(base, "GET", "/api/session")[0] == 401
    finally:
        stop_process(proc)


def test_exit_codes(module_router, tmp_path):
    router = module_router

    def run(*args, timeout=30):
        return subprocess.run(uavfuse_cmd("console", "--site", str(SITE), *args), check=False, cwd=ROOT, env=ENV,
                              capture_output=True, text=True, timeout=timeout)

    r = run("--connect", router, "--listen", f"0.0.0.0:{free_port()}")
    assert r.returncode == 2 and "needs --accounts" in r.stderr
    r = run("--connect", router, "--listen", "nonsense")
    assert r.returncode == 2
    bad = tmp_path / "accounts"
    bad.write_text("alice:root:scrypt$1$1$1$00$00\n")
    r = run("--connect", router, "--accounts", str(bad), "--listen", f"127.0.0.1:{free_port()}")
    assert r.returncode == 2 and "accounts:1" in r.stderr
    proc, base = start_console(SITE, router, tmp_path / "c.log")
    try:
        port = base.rsplit(":", 1)[1]
        r = run("--connect", router, "--listen", f"127.0.0.1:{port}")
        assert r.returncode == 3 and "cannot listen" in r.stderr
    finally:
        stop_process(proc)
    site = tmp_path / "site.toml"
    site.write_text(SITE.read_text().replace('connect = ["tcp/127.0.0.1:7447"]',
                                             'connect = ["tcp/127.0.0.1:7447"]\nconnect_timeout_ms = 1000'))
    r = subprocess.run(uavfuse_cmd("console", "--site", str(site), "--connect", f"tcp/127.0.0.1:{free_port()}",
                                   "--listen", f"127.0.0.1:{free_port()}"), check=False, cwd=ROOT, env=ENV, capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 3 and "bus unavailable" in r.stderr


def test_https_with_a_site_ca_certificate(module_router, tmp_path):
    import ssl
    import urllib.request

    from services.ops.certs import init_ca, issue

    ca_crt, _ = init_ca(tmp_path, "uavfuse-test-ca")
    crt, key = issue(tmp_path, "console", tmp_path)
    port = free_port()
    proc = subprocess.Popen(uavfuse_cmd("console", "--site", str(SITE), "--connect", module_router, "--listen",
                                        f"127.0.0.1:{port}", "--https-cert", str(crt), "--https-key", str(key)),
                            cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ctx = ssl.create_default_context(cafile=str(ca_crt))
        deadline = time.monotonic() + 20
        while True:
            try:
                r = urllib.request.urlopen(f"https://localhost:{port}/healthz", context=ctx, timeout=2)
                break
            except OSError:
                assert time.monotonic() < deadline and proc.poll() is None, "the HTTPS console did not come up"
                time.sleep(0.2)
        assert r.status == 200 and "max-age" in r.headers["Strict-Transport-Security"]
        with pytest.raises(OSError):  # a client without the site CA refuses the console's certificate
            urllib.request.urlopen(f"https://localhost:{port}/healthz", context=ssl.create_default_context(),
                                   timeout=2)
    finally:
        stop_process(proc)
