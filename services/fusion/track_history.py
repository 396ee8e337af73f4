"""Track-list history in SQLite: one published track list a period, kept for a number of hours.

Table ``track_lists`` (in the alert history's file), one row per stored list, keyed by its
``stamp_ns`` (wall time of the fusion step that made it, ns since the epoch); the encoded wire
payload is stored as published. :meth:`TrackHistory.offer` keeps the first list of every
``period_s`` and deletes the rows older than ``keep_s`` as it goes. :meth:`TrackHistory.query`
returns the first stored list of every ``step_ns`` bucket in ``[since_ns, until_ns)``, so that a
replay of hours comes back at the resolution the caller can draw, thinned further (every k-th) to
at most ``MAX_REPLY_BYTES`` of payloads. Queries read on their own connection (WAL: a reader
never blocks the service loop's writes). At 1 Hz for 6 h a site of 10 tracks keeps about
100 MB, of 200 tracks about 2 GB, in the history file.
"""

from __future__ import annotations

import threading
from pathlib import Path

from services.fusion.history import open_store, time_range

__all__ = ["TrackHistory", "parse_track_history_parameters"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS track_lists (
    stamp_ns INTEGER PRIMARY KEY,
    n_tracks INTEGER NOT NULL,
    payload  BLOB NOT NULL
);
"""
PRUNE_EVERY = 60  # stored lists between two deletions of the expired ones
MAX_ROWS = 20_000  # one query's answer at most
MAX_REPLY_BYTES = 32 << 20  # payload bytes in one answer at most (thinned to fit)
_CHUNK = 500  # stamps per payload fetch


class TrackHistory:
    """Stored track lists at ``path`` (the alert history's SQLite file; created if missing).

    period_s : the shortest time between two stored lists (s); keep_s : how long a list is kept (s).
    """

    def __init__(self, path: str | Path, period_s: float = 1.0, keep_s: float = 6 * 3600.0):
        if period_s <= 0 or keep_s <= 0:
            raise ValueError("period_s and keep_s must be positive")
        self.path = str(path)
        self.period_ns, self.keep_ns = int(period_s * 1e9), int(keep_s * 1e9)
        self._db = open_store(self.path, _SCHEMA)
        self._lock = threading.Lock()
        # queries read on a connection of their own (":memory:" has one database per connection)
        self._rdb = self._db if self.path == ":memory:" else open_store(self.path, _SCHEMA)
        self._rlock = self._lock if self.path == ":memory:" else threading.Lock()
        with self._lock:
            last = self._db.execute("SELECT MAX(stamp_ns) FROM track_lists").fetchone()[0]
        self._last_ns = int(last) if last is not None else None
        self._since_prune = PRUNE_EVERY  # prune on the first store after a start
        self.stored = 0

    def close(self) -> None:
        with self._lock:
            self._db.close()
        if self._rdb is not self._db:
            with self._rlock:
                self._rdb.close()

    def offer(self, stamp_ns: int, n_tracks: int, payload: bytes) -> bool:
        """Store this list if ``period_s`` has passed since the last stored one; whether it was stored."""
        stamp_ns = int(stamp_ns)
        if self._last_ns is not None and stamp_ns - self._last_ns < self.period_ns:
            return False
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO track_lists (stamp_ns, n_tracks, payload) VALUES (?, ?, ?)",
                             (stamp_ns, int(n_tracks), payload))
            self._since_prune += 1
            if self._since_prune >= PRUNE_EVERY:
                self._db.execute("DELETE FROM track_lists WHERE stamp_ns < ?", (stamp_ns - self.keep_ns,))
                self._since_prune = 0
        self._last_ns = stamp_ns
        self.stored += 1
        return True

    def query(self, since_ns: int | None = None, until_ns: int | None = None, step_ns: int | None = None,
              limit: int = MAX_ROWS, max_bytes: int = MAX_REPLY_BYTES) -> list[tuple[int, bytes]]:
        """``(stamp_ns, payload)`` in time order: the first stored list of each ``step_ns`` bucket
        (every stored one without ``step_ns``) with ``since_ns <= stamp_ns < until_ns``, every k-th
        of them where all would exceed ``max_bytes``."""
        where, args = time_range("stamp_ns", since_ns, until_ns)
        limit = max(0, min(int(limit), MAX_ROWS))
        if step_ns:  # the stamps first (the index alone), then only their payloads
            sql = (f"SELECT stamp_ns, length(payload) FROM track_lists WHERE stamp_ns IN (SELECT MIN(stamp_ns) "
                   f"FROM track_lists {where} GROUP BY stamp_ns / ?) ORDER BY stamp_ns LIMIT ?")
            args += [int(step_ns), limit]
        else:
            sql = f"SELECT stamp_ns, length(payload) FROM track_lists {where} ORDER BY stamp_ns LIMIT ?"
            args.append(limit)
        with self._rlock:
            picked = self._rdb.execute(sql, args).fetchall()
        total = sum(n for _, n in picked)
        if total > max_bytes:
            k = -(-total // max(1, max_bytes))
            picked = picked[::k]
        stamps = [int(t) for t, _ in picked]
        out: dict[int, bytes] = {}
        with self._rlock:
            for i in range(0, len(stamps), _CHUNK):
                part = stamps[i:i + _CHUNK]
                rows = self._rdb.execute(f"SELECT stamp_ns, payload FROM track_lists WHERE stamp_ns IN "
                                         f"({','.join('?' * len(part))})", part).fetchall()
                out.update((int(t), bytes(p)) for t, p in rows)
        return [(t, out[t]) for t in stamps if t in out]

    def count(self) -> int:
        with self._rlock:
            return int(self._rdb.execute("SELECT COUNT(*) FROM track_lists").fetchone()[0])


def parse_track_history_parameters(params: str) -> dict:
    """Zenoh selector parameters ``since_ns=..;until_ns=..;step_ns=..;limit=..`` -> query kwargs.

    Separators ``;`` or ``&``; unknown names, non-integers and a step or limit below 1 raise ``ValueError``.
    """
    out: dict = {}
    for part in filter(None, str(params).replace("&", ";").split(";")):
        name, _, value = part.partition("=")
        if name not in ("since_ns", "until_ns", "step_ns", "limit"):
            raise ValueError(f"unknown track history parameter {name!r} (since_ns, until_ns, step_ns, limit)")
        try:
            out[name] = int(value)
        except ValueError:
            raise ValueError(f"{name} must be an integer, got {value!r}") from None
        if name in ("step_ns", "limit") and out[name] < 1:
            raise ValueError(f"{name} must be at least 1, got {out[name]}")
    return out
