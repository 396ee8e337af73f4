"""Structured one-line logging and the counted, rate-limited rejection log.

Every service logs ``ts level logger msg key=value ...`` lines (logfmt: a value with a space,
``=``, quote or line break is double-quoted, line breaks written ``\n``). Under systemd
(``$JOURNAL_STREAM`` names stderr's device and inode: stderr is the journal, not a pipe a
child inherited the variable with) each line starts with its syslog priority,
``<3>`` for errors, ``<4>`` warnings, ``<6>`` info, ``<7>`` debug, which journald reads as
the entry's priority (``journalctl -p err`` shows the errors). Bad input is counted by
reason in :class:`RejectCounter`, which writes at most one line per reason per interval
(never one per message under a flood) and reports the counts for status queries.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections import Counter

__all__ = ["setup_logging", "RejectCounter", "kv"]


def kv(**fields) -> str:
    """Format fields as ``k=v`` pairs for a log line."""
    parts = []
    for k, v in fields.items():
        if isinstance(v, float):
            v = f"{v:.4g}"
        s = str(v)
        if not s or any(c in s for c in ' ="\n\r\t'):
            s = '"' + s.replace('"', "'").replace("\r", "").replace("\n", "\\n").replace("\t", " ") + '"'
        parts.append(f"{k}={s}")
    return " ".join(parts)


SYSLOG_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


class _Formatter(logging.Formatter):
    def __init__(self, journal: bool = False):
        super().__init__()
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z"
        msg = record.getMessage()
        line = f"{ts} {record.levelname.lower()} {record.name} {msg}"
        if record.exc_info:
            line += " exc=" + repr(self.formatException(record.exc_info).splitlines()[-1])
        if self.journal:
            line = f"<{SYSLOG_PRIORITY.get(record.levelno, 6)}>" + line.replace("\n", " | ")
        return line


def stderr_is_journal() -> bool:
    """True when stderr is the journald stream systemd set up (``$JOURNAL_STREAM`` = ``dev:inode``)."""
    want = os.environ.get("JOURNAL_STREAM", "")
    try:
        st = os.fstat(sys.stderr.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return bool(want) and want == f"{st.st_dev}:{st.st_ino}"


def setup_logging(level: str = "info") -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter(journal=stderr_is_journal()))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(getattr(logging, str(level).upper(), logging.INFO))


class RejectCounter:
    """Counts rejected inputs by reason; logs one line per reason per ``interval_s``."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0, message: str = "rejected"):
        self.log = logger
        self.interval_s = interval_s
        self.message = message
        self.counts: Counter[str] = Counter()
        self._last_logged: dict[str, float] = {}
        self._since_log: Counter[str] = Counter()
        self._lock = threading.Lock()

    def reject(self, reason: str, detail: str = "", source: str = "") -> None:
        now = time.monotonic()
        with self._lock:
            self.counts[reason] += 1
            self._since_log[reason] += 1
            last = self._last_logged.get(reason)
            if last is not None and now - last < self.interval_s:
                return
            n = self._since_log.pop(reason)
            self._last_logged[reason] = now
        self.log.warning("%s %s", self.message, kv(reason=reason, count=n, total=self.counts[reason], source=source,
                                            detail=detail[:200]))

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)
