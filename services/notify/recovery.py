"""Alerts missed on Zenoh, fetched back from the fusion service's history.

Alert ids are consecutive per site and fusion stores every alert in its history before it
publishes it, so when the service sees alert ``n`` after ``m < n - 1``, alerts ``m+1 ..
n-1`` were lost on the way (a router restart, a congested link: fusion publishes alerts with
DROP) and are already in the history. :meth:`GapRecovery.request` (the service's thread,
never blocking) asks for them; a worker thread queries ``uavfuse/<site>/fusion/history``
between the two alerts' ``published_ns`` and hands the missing ones back through
:meth:`GapRecovery.take`, and the service then notifies them like live ones (later than
their neighbours: a receiver orders by ``alert_id`` or ``published_ns``). Ids the history
does not have (fusion down, its history reset) are counted as ``unrecovered``.

At start, :meth:`GapRecovery.catch_up` does the same for the alerts published while the
service was down: every alert after the last one it saw (``<dead_letter>.state``, written by
:func:`save_state` as it goes and at the stop), published at most ``[notify] catch_up_s``
ago. The service drops any alert it has already routed, live or recovered, by id.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from collections import Counter
from pathlib import Path

from common import keys
from common.logs import RejectCounter, kv
from common.messages import Alert

__all__ = ["GapRecovery", "load_state", "save_state"]

log = logging.getLogger("uavfuse.notify.recovery")


class GapRecovery:
    """One worker thread asking fusion's history for the alerts between two seen ones."""

    def __init__(self, bus, site: str, capacity: int = 256, timeout_s: float = 5.0):
        self.bus, self.site, self.timeout_s = bus, site, timeout_s
        # (ids wanted, or None: every id after after_id), since_ns, until_ns, after_id
        self._requests: queue.Queue[tuple[frozenset[int] | None, int, int, int]] = queue.Queue(maxsize=capacity)
        self._found: queue.Queue[Alert] = queue.Queue()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()  # requested, recovered, unrecovered
        self.rejects = RejectCounter(log)
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="notify-recovery", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def request(self, missing: range, since_ns: int, until_ns: int) -> None:
        """Ask for the alert ids ``missing``, published within [since_ns, until_ns]; never blocks."""
        self._count("requested", len(missing))
        try:
            self._requests.put_nowait((frozenset(missing), since_ns, until_ns, -1))
        except queue.Full:
            self._count("unrecovered", len(missing))
            log.warning("gap recovery queue full %s", kv(missing=len(missing), first=missing[0]))

    def catch_up(self, after_id: int, since_ns: int) -> None:
        """Ask for every alert after ``after_id`` published since ``since_ns`` (at start)."""
        self._requests.put((None, since_ns, 2**63 - 1, after_id))

    def take(self) -> list[Alert]:
        """The alerts recovered since the last call (the service's thread)."""
        out = []
        while True:
            try:
                out.append(self._found.get_nowait())
            except queue.Empty:
                return out

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def _count(self, what: str, n: int) -> None:
        with self._lock:
            self.counts[what] += n

    def _run(self) -> None:
        from services.alerts_cli import _history_alerts  # the one reader of history replies

        key = keys.fusion(self.site, "history")
        while not self._stop.is_set():
            try:
                missing, since_ns, until_ns, after_id = self._requests.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                replies = self.bus.query(f"{key}?since_ns={since_ns};until_ns={until_ns}", timeout_s=self.timeout_s)
            except Exception as err:  # noqa: BLE001 -- a closed session or a bad reply must not end recovery
                replies = []
                log.warning("history query failed %s", kv(error=err))
            found = {a.alert_id: a for r in replies for a in _history_alerts(r.payload, r.key, self.rejects)
                     if (a.alert_id in missing if missing is not None else a.alert_id > after_id)
                     and a.site == self.site}
            for alert_id in sorted(found):
                self._found.put(found[alert_id])
            self._count("recovered" if missing is not None else "caught_up", len(found))
            if missing is None:
                log.info("caught up %s", kv(alerts=len(found), after_id=after_id, replies=len(replies)))
            elif len(found) < len(missing):
                self._count("unrecovered", len(missing) - len(found))
                log.warning("alerts missed on Zenoh and not in fusion's history %s",
                            kv(missing=len(missing) - len(found), first=min(missing - set(found))))


def load_state(path: Path) -> tuple[int, int] | None:
    """(last alert id, its published_ns) from a state file, or None (none yet, or unreadable)."""
    try:
        d = json.loads(path.read_text())
        return int(d["last_alert_id"]), int(d["last_published_ns"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def save_state(path: Path, last_alert_id: int, last_published_ns: int) -> None:
    """Write the state file atomically (a crash leaves the old one or the new one)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"last_alert_id": last_alert_id, "last_published_ns": last_published_ns,
                               "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}))
    os.replace(tmp, path)
