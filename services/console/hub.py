"""WebSocket fan-out: each browser gets its own bounded queue; a slow one is resynchronised.

A message is serialised once (:meth:`Hub.broadcast`) and offered to every client (with the
loop's clock, so :attr:`Hub.queue_wait` counts how long messages waited in the queues for their
socket: the console's share of a page's delay, ms). A client
whose queue is full (a frozen or slow browser) loses what is queued and gets one fresh
snapshot when it catches up, so it never sees a gap silently and never holds up the others.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Callable

from services.ops.metrics import LatencyHistogram

__all__ = ["Client", "Hub"]

log = logging.getLogger("uavfuse.console.hub")
RESYNC = object()
WAIT_BUCKETS_MS = (1, 5, 10, 25, 50, 100, 250, 500, 1000)


def dumps(msg: dict) -> str:
    return json.dumps(msg, separators=(",", ":"))


class Client:
    """One connected page: its session and its outgoing queue."""

    def __init__(self, ws, session, capacity: int):
        self.ws = ws
        self.session = session
        self.queue: asyncio.Queue = asyncio.Queue(capacity)
        self.resyncs = 0

    def offer(self, text: str) -> bool:
        """Queue ``text``; False (and a resync queued) when the client had fallen behind."""
        try:
            self.queue.put_nowait((text, time.monotonic()))
            return True
        except asyncio.QueueFull:
            while not self.queue.empty():
                self.queue.get_nowait()
            self.queue.put_nowait((RESYNC, time.monotonic()))
            self.resyncs += 1
            return False


class Hub:
    """The set of connected pages; ``snapshot()`` gives what a (re)synchronised page needs."""

    def __init__(self, snapshot: Callable[[], dict], capacity: int = 256):
        self.snapshot = snapshot
        self.capacity = capacity
        self.clients: set[Client] = set()
        self.sent = 0
        self.resyncs = 0
        self.connections = 0
        self.queue_wait = LatencyHistogram(WAIT_BUCKETS_MS)  # offered -> handed to the socket, ms

    def broadcast(self, msg: dict) -> None:
        if not self.clients:
            return
        text = dumps(msg)
        for c in list(self.clients):
            if not c.offer(text):
                self.resyncs += 1

    async def serve(self, ws, session, first: dict) -> None:
        """Send ``first`` and the snapshot, then the queue, until the socket closes."""
        c = Client(ws, session, self.capacity)
        self.clients.add(c)
        self.connections += 1
        sender = asyncio.current_task()
        receiver = asyncio.create_task(self._discard_incoming(ws, sender))
        try:
            await ws.send_text(dumps(first))
            await ws.send_text(dumps(self.snapshot()))
            while True:  # one await per message: no task per message
                item, t_offer = await c.queue.get()
                self.queue_wait.book((time.monotonic() - t_offer) * 1e3)
                await ws.send_text(dumps(self.snapshot()) if item is RESYNC else item)
                self.sent += 1
        except asyncio.CancelledError:
            if not receiver.done():
                raise  # the server is stopping, not the page
        except Exception as err:  # noqa: BLE001 -- a page that went away ends its own loop only
            log.debug("websocket closed: %s", err)
        finally:
            self.clients.discard(c)
            receiver.cancel()

    @staticmethod
    async def _discard_incoming(ws, sender: asyncio.Task) -> None:
        """Read (and ignore) what the page sends; on its close, stop ``sender``. Pages only listen."""
        try:
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    return
        except Exception as err:  # noqa: BLE001 -- a broken socket is a close
            log.debug("websocket receive ended: %s", err)
        finally:
            sender.cancel()
