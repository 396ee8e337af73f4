"""The dead-letter file: every notification that was not delivered, one JSON object per line.

A line is written when a sink gives a notification up: its retries ran out (``failed``), the
receiver refused it for good (``refused``: an HTTP 4xx other than 408/425/429), its queue was
full (``overflow``), or the service stopped before it was delivered (``shutdown``). Each line::

    {"ts": "2026-12-20T17:00:00.123Z", "sink": "ops-room", "reason": "failed", "attempts": 6,
     "error": "timed out", "alert": {...the alert as the sink would have sent it...}}

Lines are flushed to the operating system as they are written (a crash of the service loses
none; a power cut may lose the last ones), from any thread. The file is only ever appended to;
rotate it with ``logrotate``'s ``copytruncate``. Replaying it is the operator's choice (each
``alert`` is the body a webhook would have received, unsigned).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import Counter
from pathlib import Path

__all__ = ["REASONS", "DeadLetter"]

REASONS = ("failed", "refused", "overflow", "shutdown")


class DeadLetter:
    """An append-only JSON-lines file of undelivered notifications, with counts by sink and reason."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a", encoding="utf-8", buffering=1)  # noqa: SIM115 -- held open, closed in close()
        self._lock = threading.Lock()
        self._dirty = False  # written since open: fsync at close
        self.by_sink: Counter[str] = Counter()
        self.by_reason: Counter[str] = Counter()

    def write(self, sink: str, reason: str, alert_doc: dict, attempts: int = 0, error: str = "") -> None:
        now = time.time()
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now)) + f".{int(now % 1 * 1000):03d}Z"
        line = json.dumps({"ts": ts, "sink": sink, "reason": reason, "attempts": attempts, "error": error[:500],
                           "alert": alert_doc}, separators=(",", ":"))
        with self._lock:
            if not self._f.closed:
                self._f.write(line + "\n")
                self._dirty = True
            self.by_sink[sink] += 1
            self.by_reason[reason] += 1

    def close(self) -> None:
        with self._lock:
            if self._f.closed:
                return
            self._f.flush()
            if self._dirty:
                try:
                    os.fsync(self._f.fileno())
                except OSError:
                    pass
            self._f.close()
