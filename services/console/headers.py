"""Security headers on every HTTP response, as a pure ASGI middleware (WebSockets pass through).

Content-Security-Policy allows only this origin's scripts, styles, images and sockets
(no inline script, no framing, no foreign form targets); ``nosniff``, ``DENY`` framing,
referrers only to this origin (no-referrer would make form posts send ``Origin: null``), a same-origin opener policy, no powerful features; ``no-store`` on everything
but static files; HSTS when served over TLS.
"""

from __future__ import annotations

__all__ = ["CSP", "SecurityHeaders"]

CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
       "connect-src 'self'; font-src 'self'; form-action 'self'; frame-ancestors 'none'; base-uri 'none'")
_COMMON = [
    (b"content-security-policy", CSP.encode()),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"same-origin"),  # no-referrer makes form posts say Origin: null
    (b"cross-origin-opener-policy", b"same-origin"),
    (b"cross-origin-resource-policy", b"same-origin"),
    (b"permissions-policy", b"camera=(), microphone=(), geolocation=(), usb=(), payment=()"),
]


class SecurityHeaders:
    """Wraps an ASGI app; adds the header set to each ``http.response.start``."""

    def __init__(self, app, tls: bool = False):
        self.app = app
        self.tls = tls

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        static = scope.get("path", "").startswith("/static/")

        async def _send(message):
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"server"]
                headers += _COMMON
                headers.append((b"cache-control", b"private, max-age=300" if static else b"no-store"))
                if self.tls:
                    headers.append((b"strict-transport-security", b"max-age=31536000"))
                message = {**message, "headers": headers}
            await send(message)

        return await self.app(scope, receive, _send)
