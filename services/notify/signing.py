"""Webhook signatures: HMAC-SHA256 over the timestamp and the body, and how a receiver checks one.

Every POST carries two headers::

    X-Uavfuse-Timestamp: 1766246400                      (Unix seconds when this attempt was signed)
    X-Uavfuse-Signature: v1=<64 hex digits>              (HMAC-SHA256(key, b"<timestamp>." + body))

The key is the sink's secret (``secret_file``: its first line, surrounding whitespace
removed; or ``secret_env``), as UTF-8 bytes. A receiver recomputes the HMAC over the raw
request body exactly as received, compares it in constant time, and refuses a timestamp
more than a few minutes from its own clock (a replayed request): :func:`verify` does all
three. Each retry is signed afresh (new timestamp); ``X-Uavfuse-Delivery`` stays the same
for every attempt at one notification, so a receiver can drop duplicates by it.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import time
from pathlib import Path

__all__ = ["SIGNATURE_HEADER", "TIMESTAMP_HEADER", "SecretError", "load_secret", "sign", "signature_headers", "verify"]

TIMESTAMP_HEADER = "X-Uavfuse-Timestamp"
SIGNATURE_HEADER = "X-Uavfuse-Signature"
VERSION = "v1"


class SecretError(ValueError):
    """A sink's secret cannot be read (file missing or empty, variable unset)."""


def load_secret(secret_file: str | None, secret_env: str | None, environ: dict | None = None) -> bytes:
    """The HMAC key from a file (first line, stripped) or an environment variable; :class:`SecretError` if none."""
    if secret_file is not None:
        try:
            text = Path(secret_file).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise SecretError(f"cannot read secret_file {secret_file}: {getattr(err, 'strerror', None) or err}") from None
        key = (text.splitlines() or [""])[0].strip()
        if not key:
            raise SecretError(f"secret_file {secret_file} is empty")
        return key.encode()
    env = os.environ if environ is None else environ
    key = (env.get(secret_env or "") or "").strip()
    if not key:
        raise SecretError(f"environment variable {secret_env} (secret_env) is not set or empty")
    return key.encode()


def sign(key: bytes, timestamp_s: int, body: bytes) -> str:
    """``v1=<hex>``: HMAC-SHA256 of ``b"<timestamp_s>." + body`` under ``key``."""
    mac = hmac.new(key, f"{int(timestamp_s)}.".encode() + body, hashlib.sha256).hexdigest()
    return f"{VERSION}={mac}"


def signature_headers(key: bytes, body: bytes, now_s: float | None = None) -> dict[str, str]:
    """The two signature headers for one attempt at posting ``body``."""
    ts = int(time.time() if now_s is None else now_s)
    return {TIMESTAMP_HEADER: str(ts), SIGNATURE_HEADER: sign(key, ts, body)}


def verify(key: bytes, timestamp: str | None, signature: str | None, body: bytes, *,
           now_s: float | None = None, tolerance_s: float = 300.0) -> bool:
    """Receiver side: True when ``signature`` is ``body``'s under ``key`` and ``timestamp`` is recent.

    ``timestamp`` and ``signature`` are the header values as received (None when absent).
    """
    if not timestamp or not signature or not timestamp.isdigit():
        return False
    now = time.time() if now_s is None else now_s
    if abs(now - int(timestamp)) > tolerance_s:
        return False
    return hmac.compare_digest(sign(key, int(timestamp), body), signature.strip())
