"""Alert history in SQLite: every alert is written here before it is published.

One table, one row per alert, keyed by ``alert_id`` (so ids keep increasing across
restarts: the service starts at one past the newest stored id). The encoded wire
payload is stored as is, so a history reply is byte-for-byte what was published.

Queries filter on ``published_ns`` (wall time the service published the alert, ns since
the epoch; ``since_ns`` inclusive, ``until_ns`` exclusive) and on ``label``. Safe to use
from the service loop and the queryable's worker thread (one connection, one lock).

Acknowledgements (schema version 3): table ``acks``, one row per acknowledged alert (who,
when, note, the request id); table ``critical`` lists every critical alert as it is stored,
so the unacknowledged ones survive a restart; table ``escalated``, per critical alert, the
re-notifications sent and the capture time of the last (from each stored ``escalate``), so
a restarted fusion resumes them (:meth:`AlertHistory.open_escalations`). All are created in
an older history file on first open (``CREATE TABLE IF NOT EXISTS``); the alerts table is
unchanged.
"""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

from common.codec import WireError, decode, encode
from common.messages import CLASSES, Alert

__all__ = ["AlertHistory", "open_store", "parse_history_parameters", "time_range"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS alerts (
    alert_id     INTEGER PRIMARY KEY,
    track_id     INTEGER NOT NULL,
    event        TEXT NOT NULL,
    label        TEXT NOT NULL,
    stamp_ns     INTEGER NOT NULL,
    published_ns INTEGER NOT NULL,
    payload      BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS alerts_published ON alerts (published_ns);
CREATE TABLE IF NOT EXISTS acks (
    alert_id   INTEGER PRIMARY KEY,
    by_name    TEXT NOT NULL,
    note       TEXT NOT NULL,
    ack_ns     INTEGER NOT NULL,
    request_id TEXT NOT NULL,
    ack_alert_id INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS critical (
    alert_id INTEGER PRIMARY KEY,
    track_id INTEGER NOT NULL,
    zone     TEXT
);
CREATE TABLE IF NOT EXISTS escalated (
    alert_id INTEGER PRIMARY KEY,
    count    INTEGER NOT NULL,
    last_ns  INTEGER NOT NULL
);
"""


def open_store(path: str, schema: str) -> sqlite3.Connection:
    """The history file at ``path`` (its folder made; WAL unless ``:memory:``) with ``schema`` created."""
    if path != ":memory:":
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    db = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=5.0)
    if path != ":memory:":
        db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=NORMAL")
    db.executescript(schema)
    return db


def time_range(column: str, since_ns: int | None, until_ns: int | None) -> tuple[str, list[int]]:
    """``WHERE`` clause (and its arguments) for ``since_ns <= column < until_ns``; None: no bound."""
    sql, args = "WHERE 1=1", []
    if since_ns is not None:
        sql += f" AND {column} >= ?"
        args.append(int(since_ns))
    if until_ns is not None:
        sql += f" AND {column} < ?"
        args.append(int(until_ns))
    return sql, args


class AlertHistory:
    """The SQLite alert store at ``path`` (created if missing)."""

    def __init__(self, path: str | Path):
        self.path = str(path)
        self._db = open_store(self.path, _SCHEMA)
        self._lock = threading.Lock()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def next_ids(self) -> tuple[int, int]:
        """(next alert id, next track id): one past the newest stored, 1 when empty."""
        with self._lock:
            a, t = self._db.execute("SELECT MAX(alert_id), MAX(track_id) FROM alerts").fetchone()
        return (a or 0) + 1, (t or 0) + 1

    def append(self, alert: Alert, payload: bytes | None = None) -> bytes:
        """Store one alert durably; returns its encoded payload (to publish)."""
        data = encode(alert) if payload is None else payload
        with self._lock:
            self._db.execute(
                "INSERT INTO alerts (alert_id, track_id, event, label, stamp_ns, published_ns, payload) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (alert.alert_id, alert.track_id, alert.event, alert.label, alert.stamp_ns, alert.published_ns, data))
            if alert.severity == "critical" and alert.event != "escalate":
                self._db.execute("INSERT INTO critical (alert_id, track_id, zone) VALUES (?, ?, ?)",
                                 (alert.alert_id, alert.track_id, alert.zone))
            elif alert.event == "escalate" and alert.about_alert_id is not None:
                self._db.execute("INSERT INTO escalated (alert_id, count, last_ns) VALUES (?, ?, ?) ON CONFLICT "
                                 "(alert_id) DO UPDATE SET count = excluded.count, last_ns = excluded.last_ns",
                                 (alert.about_alert_id, alert.renotify, alert.stamp_ns))
        return data

    def payload(self, alert_id: int) -> bytes | None:
        """The stored payload of one alert, or None."""
        with self._lock:
            row = self._db.execute("SELECT payload FROM alerts WHERE alert_id = ?", (int(alert_id),)).fetchone()
        return None if row is None else bytes(row[0])

    def record_ack(self, alert_id: int, by: str, note: str, ack_ns: int, request_id: str, ack_alert_id: int) -> bool:
        """Store an acknowledgement; False if ``alert_id`` was acknowledged before (nothing changed)."""
        with self._lock:
            cur = self._db.execute(
                "INSERT OR IGNORE INTO acks (alert_id, by_name, note, ack_ns, request_id, ack_alert_id) "
                "VALUES (?, ?, ?, ?, ?, ?)", (int(alert_id), by, note, int(ack_ns), request_id, int(ack_alert_id)))
        return cur.rowcount == 1

    def ack_of(self, alert_id: int) -> dict | None:
        """``{"by", "note", "ack_ns", "request_id", "ack_alert_id"}`` of an acknowledged alert, or None."""
        with self._lock:
            row = self._db.execute("SELECT by_name, note, ack_ns, request_id, ack_alert_id FROM acks WHERE alert_id = ?",
                                   (int(alert_id),)).fetchone()
        return None if row is None else dict(zip(("by", "note", "ack_ns", "request_id", "ack_alert_id"), row))

    def unacked_critical(self, limit: int = 1000) -> list[int]:
        """Ids of the critical alerts no one has acknowledged, oldest first."""
        with self._lock:
            rows = self._db.execute("SELECT c.alert_id FROM critical c LEFT JOIN acks a ON a.alert_id = c.alert_id "
                                    "WHERE a.alert_id IS NULL ORDER BY c.alert_id LIMIT ?", (int(limit),)).fetchall()
        return [int(r[0]) for r in rows]

    def open_escalations(self, limit: int = 1000) -> list[dict]:
        """The unacknowledged critical zone alerts, oldest first, as
        :meth:`services.fusion.escalation.Escalations.resume` takes them: ``{"alert_id", "track_id",
        "zone", "rule", "stamp_ns", "count": re-notifications sent, "last_ns": capture time of the
        last notification}``. A stored payload that no longer decodes is left out."""
        with self._lock:
            rows = self._db.execute(
                "SELECT c.alert_id, p.payload, e.count, e.last_ns FROM critical c JOIN alerts p ON p.alert_id = "
                "c.alert_id LEFT JOIN acks a ON a.alert_id = c.alert_id LEFT JOIN escalated e ON e.alert_id = "
                "c.alert_id WHERE a.alert_id IS NULL AND c.zone IS NOT NULL ORDER BY c.alert_id LIMIT ?",
                (int(limit),)).fetchall()
        out = []
        for aid, payload, count, last_ns in rows:
            try:
                a = decode(bytes(payload), Alert, max_bytes=64 << 20)
            except WireError:
                continue
            out.append({"alert_id": int(aid), "track_id": a.track_id, "zone": a.zone, "rule": a.zone_rule,
                        "stamp_ns": a.stamp_ns, "count": int(count or 0),
                        "last_ns": int(last_ns if last_ns is not None else a.stamp_ns)})
        return out

    def query(self, since_ns: int | None = None, until_ns: int | None = None, label: str | None = None,
              limit: int = 10_000) -> list[bytes]:
        """Encoded alerts in id order matching the filters."""
        where, args = time_range("published_ns", since_ns, until_ns)
        sql = f"SELECT payload FROM alerts {where}"
        if label is not None:
            sql += " AND label = ?"
            args.append(label)
        sql += " ORDER BY alert_id LIMIT ?"
        args.append(int(limit))
        with self._lock:
            return [bytes(r[0]) for r in self._db.execute(sql, args).fetchall()]

    def count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM alerts").fetchone()[0])


def parse_history_parameters(params: str) -> dict:
    """Zenoh selector parameters ``since_ns=..;until_ns=..;label=..`` -> query kwargs.

    Separators ``;`` or ``&``; unknown names and bad values raise ``ValueError``.
    """
    out: dict = {}
    for part in filter(None, str(params).replace("&", ";").split(";")):
        name, _, value = part.partition("=")
        if name in ("since_ns", "until_ns", "limit"):
            try:
                out[name] = int(value)
            except ValueError:
                raise ValueError(f"{name} must be an integer, got {value!r}") from None
        elif name == "label":
            if value not in (*CLASSES, "unknown"):
                raise ValueError(f"unknown label {value!r}")
            out[name] = value
        else:
            raise ValueError(f"unknown history parameter {name!r} (since_ns, until_ns, label, limit)")
    return out
