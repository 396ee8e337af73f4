"""One sink's delivery machinery: a bounded queue, one worker thread, retries, the dead letter.

:meth:`SinkWorker.offer` never blocks (the service's loop calls it; nothing here runs in a
Zenoh callback): a full queue sends the notification straight to the dead letter
(``overflow``, counted). The worker takes notifications in order and calls the sink's
:meth:`SinkWorker.deliver`, which returns once delivered or raises :class:`GiveUp`. Waits
between attempts go through :meth:`SinkWorker.pause`, which returns early when the service
stops. :meth:`SinkWorker.close` gives the worker until a deadline, then writes whatever is
still queued or in flight to the dead letter (``shutdown``): every notification offered is
counted exactly once as delivered or dead-lettered (a request that was in flight when the
service stopped may have reached its receiver as well: at least once, never lost).

Backoff: attempt ``k`` (from 1) waits ``min(max, initial * 2**(k-1))`` times a uniform
factor in [0.5, 1) before attempt ``k + 1`` ("equal jitter": retries of many notifications
spread out, and each wait is at least half the nominal one).
"""

from __future__ import annotations

import logging
import queue
import random
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from common.logs import kv
from services.notify.dead_letter import DeadLetter

__all__ = ["GiveUp", "Notification", "RateLimitedLog", "SinkWorker", "backoff_delay_s"]

log = logging.getLogger("uavfuse.notify")


@dataclass
class Notification:
    """One alert bound for one sink: the document sent, and the fields sinks route on."""

    alert_id: int
    track_id: int
    event: str
    severity: str
    zones: tuple[str, ...]
    doc: dict
    body: bytes  # the document as compact JSON (UTF-8)
    received_ns: int
    settled: bool = field(default=False, compare=False)
    to_topics: bool = True   # MQTT: publish on the alert topics
    to_state: bool = False   # MQTT: update (or clear) the track's retained state


class GiveUp(Exception):
    """The sink gives a notification up: ``reason`` (a dead-letter reason), attempts made, last error."""

    def __init__(self, reason: str, attempts: int, error: str):
        super().__init__(f"{reason} after {attempts} attempt(s): {error}")
        self.reason, self.attempts, self.error = reason, attempts, error


def backoff_delay_s(attempt: int, initial_s: float, max_s: float, rng: random.Random | None = None) -> float:
    """Seconds to wait after failed attempt ``attempt`` (1-based): exponential, capped, equal jitter."""
    nominal = min(max_s, initial_s * 2.0 ** (max(1, attempt) - 1))
    return nominal * (0.5 + 0.5 * (rng or random).random())


class RateLimitedLog:
    """At most one warning line per key per ``interval_s``, saying how many it stands for."""

    def __init__(self, logger: logging.Logger, what: str, interval_s: float = 5.0):
        self.log, self.what, self.interval_s = logger, what, interval_s
        self._last: dict[str, float] = {}
        self._since: Counter[str] = Counter()
        self._lock = threading.Lock()

    def note(self, key: str, fields: str) -> None:
        now = time.monotonic()
        with self._lock:
            self._since[key] += 1
            if now - self._last.get(key, -1e9) < self.interval_s:
                return
            n = self._since.pop(key)
            self._last[key] = now
        self.log.warning("%s %s count=%d", self.what, fields, n)


class SinkWorker:
    """Base of every sink: subclasses implement :meth:`deliver` (and may override :meth:`start`/:meth:`stop_io`)."""

    kind = "sink"

    def __init__(self, cfg, dead_letter: DeadLetter, rng: random.Random | None = None):
        self.cfg = cfg  # the sink's section of [notify] (name, severities, events, queue_capacity, ...)
        self.name = cfg.name
        self.dead_letter = dead_letter
        self.rng = rng or random.Random()
        self._q: queue.Queue[Notification] = queue.Queue(maxsize=cfg.queue_capacity)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._inflight: Notification | None = None
        self._thread: threading.Thread | None = None
        self.counts: Counter[str] = Counter()  # offered, delivered, retried, dead_lettered, overflow
        self._dl_log = RateLimitedLog(log, "notification dead-lettered")

    # -- the service's side -------------------------------------------------------------
    def accepts(self, n: Notification) -> bool:
        """Whether this sink takes ``n`` (its severity and event); called on the service's thread."""
        return self.cfg.wants(n.severity, n.event)

    def offer(self, n: Notification) -> bool:
        """Queue ``n`` for delivery; False (and dead-lettered as ``overflow``) when the queue is full."""
        self._count("offered")
        try:
            self._q.put_nowait(n)
            return True
        except queue.Full:
            self._count("overflow")
            self._settle(n, "overflow", 0, f"queue full ({self._q.maxsize})")
            return False

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"notify-{self.name}", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float) -> None:
        """Stop: the worker finishes what it can within ``timeout_s``; the rest goes to the dead letter."""
        self.request_stop()
        if self._thread is not None:
            self._thread.join(max(0.0, timeout_s))
        left = []
        while True:
            try:
                left.append(self._q.get_nowait())
            except queue.Empty:
                break
        with self._lock:
            if self._inflight is not None:  # the worker is stuck in a delivery: book it now
                left.append(self._inflight)
        for n in left:
            self._settle(n, "shutdown", 0, "service stopped before delivery")
        self.stop_io()

    def request_stop(self) -> None:
        """Tell the worker to stop (no waiting): :meth:`close` does the rest."""
        self._stop.set()

    def depth(self) -> int:
        return self._q.qsize() + (self._inflight is not None)

    # -- the worker's side --------------------------------------------------------------
    def deliver(self, n: Notification) -> None:  # pragma: no cover - every sink overrides it
        raise NotImplementedError

    def stop_io(self) -> None:
        """Release the sink's connections (after the worker stopped or was given up on)."""

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def pause(self, seconds: float) -> bool:
        """Wait ``seconds`` between attempts; False when the service is stopping (give up then)."""
        return not self._stop.wait(seconds)

    def retried(self) -> None:
        self._count("retried")

    def _count(self, what: str) -> None:
        with self._lock:
            self.counts[what] += 1

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                n = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            with self._lock:
                stopping = self._stop.is_set()
                if not stopping:
                    self._inflight = n
            if stopping:  # taken from the queue just as close() emptied it
                self._settle(n, "shutdown", 0, "service stopped before delivery")
                return
            try:
                self.deliver(n)
            except GiveUp as g:
                self._settle(n, g.reason, g.attempts, g.error)
            except Exception as err:
                log.exception("sink failed %s", kv(sink=self.name, alert_id=n.alert_id))
                self._settle(n, "failed", 0, f"{type(err).__name__}: {err}")
            else:
                self._settle(n, None, 0, "")
            finally:
                with self._lock:
                    self._inflight = None

    def _settle(self, n: Notification, reason: str | None, attempts: int, error: str) -> None:
        """Book ``n`` once: delivered (``reason`` None) or dead-lettered with ``reason``."""
        with self._lock:
            if n.settled:
                return
            n.settled = True
            self.counts["delivered" if reason is None else "dead_lettered"] += 1
        if reason is None:
            return
        self.dead_letter.write(self.name, reason, n.doc, attempts, error)
        self._dl_log.note(reason, kv(sink=self.name, reason=reason, alert_id=n.alert_id, attempts=attempts,
                                     error=error[:120]))
