"""The bus's channels: what a Zenoh callback hands to the caller's thread, and how it is drained.

:class:`Inbox` is a bounded queue that a Zenoh callback fills (the callback only copies the
payload out and enqueues it, so one slow consumer cannot stall the session's other
subscriptions, ZENOH_NOTES pitfall 2); :class:`SampleStream` drains Zenoh's own FIFO or ring
channel in bulk with no Python per sample on Zenoh's threads. Items: :class:`Received`
``(key, payload bytes, arrival_ns)``, :class:`PresenceEvent` ``(key, alive, arrival_ns)``;
``arrival_ns`` is the wall clock (ns since the epoch) when the sample left Zenoh.
Opened and wired by :class:`common.bus.Bus`, which re-exports these names.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass

import zenoh

__all__ = ["Inbox", "PresenceEvent", "Received", "SampleStream", "discard_until"]


@dataclass(frozen=True)
class Received:
    key: str
    payload: bytes
    arrival_ns: int


@dataclass(frozen=True)
class PresenceEvent:
    key: str
    alive: bool
    arrival_ns: int


class Inbox:
    """A bounded channel fed by a Zenoh callback and drained by the caller's own thread.

    When full, the oldest item is dropped and counted in ``dropped`` (only reachable
    under overload; the counter is reported by every service's status).
    """

    def __init__(self, capacity: int):
        self._q: queue.Queue = queue.Queue(maxsize=capacity)
        self.dropped = 0
        self.received = 0

    def _push(self, item) -> None:
        self.received += 1
        while True:
            try:
                self._q.put_nowait(item)
                return
            except queue.Full:
                try:
                    self._q.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def get(self, timeout_s: float | None = None):
        """Next item, or None after ``timeout_s`` (None: wait forever)."""
        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def get_nowait(self):
        try:
            return self._q.get_nowait()
        except queue.Empty:
            return None

    def drain(self, limit: int = 1 << 30) -> list:
        out = []
        while len(out) < limit:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                break
        return out

    def __len__(self) -> int:
        return self._q.qsize()


class SampleStream:
    """One subscription's samples in a Zenoh channel, drained in bulk by the caller's thread.

    No Python runs per sample on Zenoh's threads. A lossless (FIFO) stream never drops;
    a ring stream drops the oldest when full without telling anyone (a consumer that
    must account for that counts the gaps in its messages' sequence numbers).
    ``received`` counts samples drained; ``lossless`` says which kind this is.
    """

    POLL_S = 0.002  # idle poll period of :meth:`drain_wait` (adds at most this much latency; ~2 % of a core)

    def __init__(self, subscriber, closed: threading.Event, lossless: bool):
        self._sub = subscriber
        self._closed = closed
        self.lossless = lossless
        self.received = 0
        self.discarded_at_close = 0

    def drain(self, limit: int = 4096) -> list[tuple[str, bytes, int]]:
        """Up to ``limit`` waiting samples as ``(key, payload, arrival_ns)``, oldest first; never blocks.

        ``arrival_ns`` is the wall clock when the sample was taken from the ring.
        """
        if self._closed.is_set():
            return []
        out = []
        recv, now = self._sub.try_recv, time.time_ns
        try:
            for _ in range(limit):
                s = recv()
                if s is None:
                    break
                out.append((str(s.key_expr), s.payload.to_bytes(), now()))
        except zenoh.ZError:  # the session closed under us: nothing more will come
            pass
        self.received += len(out)
        return out

    def drain_wait(self, timeout_s: float, limit: int = 4096) -> list[tuple[str, bytes, int]]:
        """:meth:`drain`, waiting (polling every ``POLL_S``) up to ``timeout_s`` for a first sample."""
        out = self.drain(limit)
        if out or timeout_s <= 0:
            return out
        deadline = time.monotonic() + timeout_s
        while not self._closed.is_set():
            time.sleep(min(self.POLL_S, max(0.0, deadline - time.monotonic())))
            out = self.drain(limit)
            if out or time.monotonic() >= deadline:
                return out
        return []


def discard_until(streams: list[SampleStream], done: threading.Event) -> None:
    """Empty the streams (counting what is thrown away) until ``done``: the bus is closing."""
    while not done.is_set():
        n = 0
        for st in streams:
            try:
                while st._sub.try_recv() is not None:
                    n += 1
                    st.discarded_at_close += 1
            except Exception:  # noqa: BLE001 -- the session is gone: nothing left to empty
                return
        if not n:
            done.wait(0.001)
