"""Webhook sink: each notification as an HTTP POST of JSON, signed, retried with backoff.

Standard library HTTP (``http.client``): one connection per attempt, ``timeout_s`` for the
connect and for each read, so a receiver that accepts and never answers costs one timeout
per attempt, on this sink's worker thread only. Headers: ``Content-Type: application/json``,
the signature pair of :mod:`services.notify.signing`, ``X-Uavfuse-Delivery``
(``<site>-<alert_id>``, the same on every attempt: the receiver's duplicate key),
``X-Uavfuse-Attempt`` (1, 2, ...), ``X-Uavfuse-Event`` and ``X-Uavfuse-Severity``.

Outcomes: 2xx delivered; 408, 425, 429, 5xx, a refused connection, a reset or a timeout
are retried (``backoff_delay_s``; a 429/503 ``Retry-After`` of seconds lengthens the wait,
up to ``backoff_max_s``) until ``max_attempts``, then dead-lettered ``failed``; any other
status (400, 401, 403, 404, 413, ...) is dead-lettered ``refused`` at once: sending the
same request again cannot help.
"""

from __future__ import annotations

import http.client
import ssl
from urllib.parse import urlsplit

from common.notify_config import WebhookSink
from common.version import package_version
from services.notify.dead_letter import DeadLetter
from services.notify.delivery import GiveUp, Notification, SinkWorker, backoff_delay_s
from services.notify.signing import signature_headers

__all__ = ["RETRY_STATUSES", "WebhookWorker", "post"]

RETRY_STATUSES = frozenset({408, 425, 429, 500, 502, 503, 504}) | frozenset(range(505, 600))
MAX_RESPONSE_BYTES = 64 << 10


class _Retry(Exception):
    def __init__(self, error: str, retry_after_s: float | None = None):
        super().__init__(error)
        self.retry_after_s = retry_after_s


def post(url: str, body: bytes, headers: dict[str, str], timeout_s: float,
         context: ssl.SSLContext | None = None) -> tuple[int, dict[str, str]]:
    """POST ``body`` to ``url``; (status, response headers). Raises OSError (incl. timeouts) on transport errors."""
    u = urlsplit(url)
    path = (u.path or "/") + (f"?{u.query}" if u.query else "")
    if u.scheme == "https":
        conn: http.client.HTTPConnection = http.client.HTTPSConnection(
            u.hostname, u.port, timeout=timeout_s, context=context or ssl.create_default_context())
    else:
        conn = http.client.HTTPConnection(u.hostname, u.port, timeout=timeout_s)
    try:
        conn.request("POST", path, body=body, headers=headers)
        resp = conn.getresponse()
        resp.read(MAX_RESPONSE_BYTES)
        return resp.status, {k.lower(): v for k, v in resp.getheaders()}
    finally:
        conn.close()


class WebhookWorker(SinkWorker):
    """One configured webhook (``[[notify.webhooks]]``) with its queue and worker thread."""

    kind = "webhook"

    def __init__(self, cfg: WebhookSink, key: bytes, site: str, dead_letter: DeadLetter, rng=None):
        super().__init__(cfg, dead_letter, rng)
        self.key, self.site = key, site
        self.context = ssl.create_default_context(cafile=cfg.ca_file) if cfg.ca_file or cfg.cert_file else None
        if cfg.cert_file:  # mutual TLS: our certificate to a receiver that asks for one
            self.context.load_cert_chain(cfg.cert_file, cfg.key_file)
        self.user_agent = f"uavfuse-notify/{package_version()}"
        self.last_error = ""

    def deliver(self, n: Notification) -> None:
        cfg = self.cfg
        for attempt in range(1, cfg.max_attempts + 1):
            try:
                self._attempt(n, attempt)
                return
            except _Retry as r:
                self.last_error = str(r)
                if attempt == cfg.max_attempts:
                    raise GiveUp("failed", attempt, str(r)) from None
                wait = backoff_delay_s(attempt, cfg.backoff_initial_s, cfg.backoff_max_s, self.rng)
                if r.retry_after_s is not None:
                    wait = max(wait, min(r.retry_after_s, cfg.backoff_max_s))
                if not self.pause(wait):
                    raise GiveUp("shutdown", attempt, f"service stopped while retrying ({r})") from None
                self.retried()
            if self.stopping:
                raise GiveUp("shutdown", attempt, "service stopped")

    def _attempt(self, n: Notification, attempt: int) -> None:
        headers = {"Content-Type": "application/json", "User-Agent": self.user_agent,
                   "X-Uavfuse-Delivery": f"{self.site}-{n.alert_id}", "X-Uavfuse-Attempt": str(attempt),
                   "X-Uavfuse-Event": n.event, "X-Uavfuse-Severity": n.severity,
                   **signature_headers(self.key, n.body)}
        try:
            status, rh = post(self.cfg.url, n.body, headers, self.cfg.timeout_s, self.context)
        except TimeoutError:
            raise _Retry(f"timed out after {self.cfg.timeout_s:g} s") from None
        except (OSError, http.client.HTTPException) as err:
            raise _Retry(f"{type(err).__name__}: {err}") from None
        if 200 <= status < 300:
            return
        if status in RETRY_STATUSES:
            ra = rh.get("retry-after", "")
            raise _Retry(f"HTTP {status}", float(ra) if ra.isdigit() else None)
        raise GiveUp("refused", attempt, f"HTTP {status}")
