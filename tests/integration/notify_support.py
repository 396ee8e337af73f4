"""What the notify tests share: webhook receivers, a real mosquitto broker, site files, processes.

The receivers are real HTTP servers on loopback (``http.server`` in threads of the test
process), each recording what it was sent and whether the signature checked out
(:func:`services.notify.signing.verify`); ``mode`` makes one answer at once, fail a number of
times first, refuse, or hang (accept the request and never answer) like a dead endpoint
behind a load balancer. The broker is Debian's ``mosquitto`` binary on a free port.
"""

from __future__ import annotations

import http.server
import json
import os
import re
import shutil
import signal
import ssl
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

from services.notify.signing import SIGNATURE_HEADER, TIMESTAMP_HEADER, verify
from tests.conftest import ROOT, SITES, free_port, wait_port

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
SECRET = "test-webhook-secret-0123456789"
MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"


class Receiver:
    """A webhook endpoint: ``mode`` is ``ok``, ``hang``, ``refuse`` (HTTP 400) or ``flaky``
    (HTTP 503 for the first ``fail_first`` attempts at each delivery, then 200)."""

    def __init__(self, mode: str = "ok", fail_first: int = 0, key: bytes = SECRET.encode(),
                 tls: tuple[Path, Path] | None = None, client_ca: Path | None = None):
        self.mode, self.fail_first, self.key = mode, fail_first, key
        self.port = free_port()
        self.url = f"{'https' if tls else 'http'}://127.0.0.1:{self.port}/hook"
        self.delivered: list[dict] = []     # bodies answered 200, in arrival order
        self.arrivals_ns: list[int] = []
        self.bad_signatures = 0
        self.attempts: Counter[str] = Counter()  # delivery id -> requests seen
        self.headers: list[dict] = []
        self._release = threading.Event()
        self._lock = threading.Lock()
        rec = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self):
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                ok = verify(rec.key, self.headers.get(TIMESTAMP_HEADER), self.headers.get(SIGNATURE_HEADER), body)
                delivery = self.headers.get("X-Uavfuse-Delivery", "")
                with rec._lock:
                    rec.attempts[delivery] += 1
                    n = rec.attempts[delivery]
                    rec.headers.append(dict(self.headers))
                    rec.bad_signatures += not ok
                if rec.mode == "hang":
                    rec._release.wait(60)
                    return
                if rec.mode == "refuse":
                    code = 400
                elif rec.mode == "flaky" and n <= rec.fail_first:
                    code = 503
                else:
                    code = 200 if ok else 401
                if code == 200:
                    with rec._lock:
                        rec.delivered.append(json.loads(body))
                        rec.arrivals_ns.append(time.time_ns())
                self.send_response(code)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *_a):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self.server.daemon_threads = True
        if tls is not None:  # (certificate, key): serve HTTPS
            ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
            ctx.load_cert_chain(str(tls[0]), str(tls[1]))
            if client_ca is not None:  # mutual TLS: only a client certificate this CA signed gets in
                ctx.verify_mode = ssl.CERT_REQUIRED
                ctx.load_verify_locations(str(client_ca))
            self.server.socket = ctx.wrap_socket(self.server.socket, server_side=True)
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self._thread.start()

    def delivered_ids(self) -> list[int]:
        with self._lock:
            return [d["alert_id"] for d in self.delivered]

    def close(self) -> None:
        self._release.set()
        self.server.shutdown()
        self.server.server_close()


def self_signed_certificate(tmp: Path, name: str = "rx") -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 (openssl), as (certificate, key); it is its own CA."""
    crt, key = tmp / f"{name}.crt", tmp / f"{name}.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                    "-keyout", str(key), "-out", str(crt), "-days", "2", "-subj", "/CN=127.0.0.1",
                    "-addext", "subjectAltName=IP:127.0.0.1"], check=True, capture_output=True)
    return crt, key


def start_mosquitto(tmp: Path, port: int | None = None, persist: bool = False) -> tuple[subprocess.Popen, int]:
    """A real mosquitto broker on loopback (anonymous; ``persist``: sessions kept in ``tmp`` across
    a restart, else none); (process, port)."""
    port = port or free_port()
    conf = tmp / f"mosquitto-{port}.conf"
    keep = f"persistence true\npersistence_location {tmp}/\n" if persist else "persistence false\n"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\n{keep}")
    proc = subprocess.Popen([MOSQUITTO, "-c", str(conf)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wait_port(port)
    return proc, port


def webhook_toml(name: str, url: str, **opts) -> str:
    lines = [f'[[notify.webhooks]]\nname = "{name}"\nurl = "{url}"\nsecret_env = "UAVFUSE_TEST_SECRET"']
    for k, v in opts.items():
        lines.append(f"{k} = {json.dumps(v)}")
    return "\n".join(lines) + "\n"


def mqtt_toml(port: int, **opts) -> str:
    lines = [f'[notify.mqtt]\nhost = "127.0.0.1"\nport = {port}']
    for k, v in opts.items():
        lines.append(f"{k} = {json.dumps(v)}")
    return "\n".join(lines) + "\n"


def demo_without_notify() -> str:
    """The demo site file's text without its example ``[notify]`` tables."""
    out, skip = [], False
    for line in (SITES / "demo.toml").read_text().splitlines():
        if re.match(r"^\[\[?[A-Za-z]", line):
            skip = re.match(r"^\[\[?notify[\].]", line) is not None
        if not skip:
            out.append(line)
    return "\n".join(out) + "\n"


def write_site(tmp: Path, sinks_toml: str | None, default_severity: str = "warning") -> Path:
    """The demo site with a ``[notify]`` section of ``sinks_toml`` (dead letter in ``tmp``; None: no section)."""
    text = demo_without_notify()
    if sinks_toml is None:
        path = tmp / "site.toml"
        path.write_text(text)
        return path
    text += (f'\n[notify]\ndefault_severity = "{default_severity}"\n'
             f'dead_letter = "{tmp / "dead-letter.jsonl"}"\n\n' + sinks_toml)
    path = tmp / "site.toml"
    path.write_text(text)
    return path


def read_dead_letter(tmp: Path) -> list[dict]:
    p = tmp / "dead-letter.jsonl"
    return [json.loads(line) for line in p.read_text().splitlines()] if p.exists() else []


def start_notify(site: Path, endpoint: str, *extra: str, secret: str = SECRET,
                 prefix: list[str] | None = None) -> subprocess.Popen:
    return subprocess.Popen([*(prefix or []), sys.executable, "-m", "services.cli", "notify", "--site", str(site), "--connect", endpoint,
                             *extra], cwd=ROOT, env={**ENV, "UAVFUSE_TEST_SECRET": secret},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def start_router_process(port: int, prefix: list[str] | None = None) -> subprocess.Popen:
    """``uavfuse router`` on loopback ``port`` (``prefix``: e.g. :func:`raised_priority`)."""
    proc = subprocess.Popen([*(prefix or []), sys.executable, "-m", "services.cli", "router", "--listen",
                             f"tcp/127.0.0.1:{port}"], cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    wait_port(port)
    return proc


def raised_priority() -> list[str]:
    """``nice -n -10`` as a command prefix where this process may raise priority (root), else nothing."""
    return ["nice", "-n", "-10"] if hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("nice") else []


def source_cmd(endpoint: str, count: int, rate_hz: float, wait_notify: bool = True, skip_every: int = 0,
               linger_s: float = 0.0, first_id: int = 0) -> list[str]:
    """The ``notify_alert_source`` command line (see its docstring for the arguments)."""
    return [sys.executable, "-m", "tests.integration.notify_alert_source", endpoint, "demo", str(count), str(rate_hz),
            "1" if wait_notify else "0", str(skip_every), str(linger_s), str(first_id)]


def run_source(endpoint: str, count: int, rate_hz: float, wait_notify: bool = True, timeout_s: float = 120.0,
               prefix: list[str] | None = None, skip_every: int = 0, linger_s: float = 0.0) -> subprocess.CompletedProcess:
    """Publish ``count`` alerts (``notify_alert_source``) and wait for it to finish (``prefix``: e.g. nice;
    ``skip_every``: alerts kept in its history but not published; ``linger_s``: it answers history that long after)."""
    return subprocess.run([*(prefix or []), *source_cmd(endpoint, count, rate_hz, wait_notify, skip_every, linger_s)],
                          cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=timeout_s, check=False)


def sigterm(proc: subprocess.Popen, timeout_s: float = 10.0) -> tuple[int, float, str]:
    """SIGTERM ``proc``: (exit code, seconds it took, its output)."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=timeout_s)
    return proc.returncode, time.monotonic() - t0, out


def expected_ids(count: int, sink_takes) -> set[int]:
    """Alert ids of the source's stream that a sink with predicate ``sink_takes(event, severity)`` gets."""
    from tests.integration.notify_alert_source import make_alert

    out = set()
    for i in range(count):
        a = make_alert("demo", i)
        if sink_takes(a.event, getattr(a, "severity", None) or "warning"):
            out.add(i)
    return out
