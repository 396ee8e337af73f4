"""The TCP link of a SAPIENT node to its DMM: connect, register, send, read, reconnect with backoff.

One worker thread owns the connection. Producers (the bridge's Zenoh loop) call :meth:`send`
with ready frames: while registered with nothing queued they are written at once from the
producer's thread, non-blocking (the worker finishes what the socket buffer did not take,
before anything else; one lock orders the writers); otherwise they go into a bounded queue
that drops the **oldest** when full (a track report superseded by a newer one is worth less
than the newer one), counted in ``dropped``, so a slow or absent DMM never holds up the
producer. The worker:

1. connects (``connect_timeout_s``); on failure waits a backoff (``backoff_initial_s``,
   doubling to ``backoff_max_s``) and tries again;
2. sends the Registration from ``registration()`` and waits ``ack_timeout_s`` for a
   RegistrationAck; a refusal (``acceptance = false``) is logged with its reasons and
   retried after the backoff;
3. once registered, sends whatever is queued (many frames per ``sendall``) and hands every
   message read from the DMM to ``on_message`` (tasks, alert acks, errors); a frame it
   cannot read is counted and answered with a SAPIENT Error, a framing error closes the link;
4. on any socket error or EOF, closes and goes back to 1. Frames queued while the link is
   down wait for the next registration (those that overflow are dropped and counted).

Frames queued before registration are not sent before the RegistrationAck. ``on_message``
runs on the worker thread: keep it short (it may call :meth:`send_priority`).
"""

from __future__ import annotations

import collections
import logging
import select
import socket
import threading
import time
from collections.abc import Callable

from common.logs import RejectCounter, kv
from services.interop.errors import FramingError, SapientError
from services.interop.framing import FrameReader, encode_frame, parse_message

__all__ = ["SapientLink"]

log = logging.getLogger("uavfuse.sapient.link")


class SapientLink:
    """A reconnecting SAPIENT client link (see the module docs)."""

    def __init__(self, host: str, port: int, registration: Callable[[], object],
                 on_message: Callable[[object], None], make_error: Callable[[bytes, list[str]], object],
                 capacity: int = 8192, connect_timeout_s: float = 2.0, ack_timeout_s: float = 5.0,
                 backoff_initial_s: float = 0.1, backoff_max_s: float = 2.0, send_timeout_s: float = 2.0):
        self.host, self.port = host, port
        self.registration, self.on_message, self.make_error = registration, on_message, make_error
        self.connect_timeout_s, self.ack_timeout_s, self.send_timeout_s = connect_timeout_s, ack_timeout_s, send_timeout_s
        self.backoff_initial_s, self.backoff_max_s = backoff_initial_s, backoff_max_s
        self._q: collections.deque[bytes] = collections.deque(maxlen=capacity)
        self._prio: collections.deque[bytes] = collections.deque(maxlen=1024)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._armed = False
        self._wlock = threading.Lock()  # one writer to the socket at a time (producer or worker)
        self._sock: socket.socket | None = None  # set while registered
        self._partial = b""  # the unsent rest of a direct write
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sapient-link", daemon=True)
        self.rejects = RejectCounter(log, message="refused from DMM")
        self.counts = collections.Counter()
        self.registered = threading.Event()
        self.dmm_node_id: str | None = None
        self.capacity = capacity

    # -- producer side --------------------------------------------------------------
    def send(self, frames: list[bytes]) -> None:
        """Send or queue frames; never blocks (the oldest queued are dropped when the queue is full).

        When registered with nothing queued, the frames are written to the socket from the caller's
        thread at once (non-blocking: what the socket buffer does not take is finished by the worker,
        before anything else): no wait for the worker thread to get the interpreter.
        """
        if self.registered.is_set() and not self._q and not self._partial and self._wlock.acquire(blocking=False):
            try:
                if self._direct(frames):
                    return
            finally:
                self._wlock.release()
        q = self._q
        over = len(q) + len(frames) - self.capacity
        if over > 0:
            self.counts["dropped"] += over
        q.extend(frames)
        self._wake()

    def _direct(self, frames: list[bytes]) -> bool:
        """Write ``frames`` now (holding the write lock); False if they must be queued instead."""
        sock = self._sock
        if sock is None or self._q or self._partial:
            return False
        data = b"".join(frames)
        try:
            n = sock.send(data, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:  # the link is failing: the worker finds out and reconnects; these wait for it
            return False
        if n < len(data):
            self._partial = data[n:]  # the rest of a frame: the worker sends it before any other
            self._wake()
        self.counts["frames_sent"] += len(frames)
        self.counts["sent_direct"] += len(frames)
        return True

    def send_priority(self, frames: list[bytes]) -> None:
        """Queue frames ahead of the reports (acks, errors): sent first once registered."""
        self._prio.extend(frames)
        self._wake()

    def _wake(self) -> None:
        if not self._armed:
            self._armed = True
            try:
                self._wake_w.send(b"x")
            except OSError:  # the wake pipe is full: the worker is already awake
                pass

    @property
    def queued(self) -> int:
        return len(self._q)

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> SapientLink:
        self._thread.start()
        return self

    def stop(self, goodbye: bytes | None = None, timeout_s: float = 1.0) -> None:
        """Stop the worker (sending ``goodbye`` first if registered); returns within ``timeout_s``."""
        self._goodbye = goodbye
        self._stop.set()
        self._wake_w.send(b"x")
        self._thread.join(timeout_s)

    # -- worker -----------------------------------------------------------------------
    def _run(self) -> None:
        backoff = self.backoff_initial_s
        while not self._stop.is_set():
            sock = self._connect()
            if sock is None:
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.backoff_max_s)
                continue
            try:
                if self._session(sock):
                    backoff = self.backoff_initial_s
            except (OSError, FramingError) as e:
                self.counts["link_errors"] += 1
                log.warning("DMM link lost %s", kv(dmm=f"{self.host}:{self.port}", error=e))
            finally:
                self.registered.clear()
                try:
                    sock.close()
                except OSError:
                    pass
            if not self._stop.is_set():
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.backoff_max_s)

    def _connect(self) -> socket.socket | None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except OSError as e:
            self.counts["connect_failures"] += 1
            if self.counts["connect_failures"] in (1, 10, 100) or self.counts["connect_failures"] % 1000 == 0:
                log.warning("DMM unreachable %s", kv(dmm=f"{self.host}:{self.port}", error=e,
                                                     failures=self.counts["connect_failures"]))
            return None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(self.send_timeout_s)
        self.counts["connects"] += 1
        return sock

    def _session(self, sock: socket.socket) -> bool:
        """Register, then pump frames both ways until the link fails or we stop. True if registered."""
        reader, pending = FrameReader(), []
        sock.sendall(encode_frame(self.registration()))
        deadline = time.monotonic() + self.ack_timeout_s
        while not self.registered.is_set():
            left = deadline - time.monotonic()
            if left <= 0 or self._stop.is_set():
                self.counts["registration_timeouts"] += 1
                log.warning("no RegistrationAck %s", kv(dmm=f"{self.host}:{self.port}", waited_s=self.ack_timeout_s))
                return False
            if not self._pump_in(sock, reader, pending, min(left, 0.1)):
                return False
            for msg in pending:
                if msg.WhichOneof("content") == "registration_ack":
                    ack = msg.registration_ack
                    if not ack.acceptance:
                        self.counts["registration_refused"] += 1
                        log.warning("registration refused %s", kv(reasons="; ".join(ack.ack_response_reason) or "-"))
                        return False
                    self.dmm_node_id = msg.node_id
                    with self._wlock:
                        self._sock, self._partial = sock, b""
                    self.registered.set()
                    self.counts["registrations"] += 1
                    log.info("registered with DMM %s", kv(dmm=f"{self.host}:{self.port}", dmm_node=msg.node_id))
                else:
                    self.counts["before_ack"] += 1
            pending.clear()
        try:
            return self._pump(sock, reader, pending)
        finally:
            with self._wlock:
                self._sock, self._partial = None, b""

    def _pump(self, sock, reader: FrameReader, pending: list) -> bool:
        while not self._stop.is_set():
            with self._wlock:
                out = [self._partial] if self._partial else []
                self._partial = b""
                n_prio = len(self._prio)
                out += [self._prio.popleft() for _ in range(n_prio)]
                q = self._q
                while q and len(out) < 4096:
                    out.append(q.popleft())
                if out:
                    sock.sendall(b"".join(out))
                    self.counts["frames_sent"] += len(out)
            if out:
                continue  # more may have arrived meanwhile
            if not self._pump_in(sock, reader, pending, 0.5):
                return True
            for msg in pending:
                try:
                    self.on_message(msg)
                except Exception as e:  # noqa: BLE001 -- a message we cannot act on must not end the link
                    self.rejects.reject("processing", f"{type(e).__name__}: {e}", "dmm")
            pending.clear()
        goodbye = getattr(self, "_goodbye", None)
        if goodbye:
            with self._wlock:
                try:
                    sock.settimeout(0.3)
                    sock.sendall(self._partial + goodbye)
                except OSError:
                    pass
        return True

    def _pump_in(self, sock, reader: FrameReader, pending: list, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the DMM or a wake-up; parse what came. False at EOF."""
        ready, _, _ = select.select([sock, self._wake_r], [], [], timeout_s)
        if self._wake_r in ready:
            try:
                self._wake_r.recv(4096)
            except BlockingIOError:
                pass
            self._armed = False
        if sock not in ready:
            return True
        data = sock.recv(65536)
        if not data:
            reader.close()  # raises TruncatedFrame if it ended inside a frame
            log.warning("DMM closed the link %s", kv(dmm=f"{self.host}:{self.port}"))
            return False
        for payload in reader.feed(data):
            try:
                pending.append(parse_message(payload))
            except SapientError as e:
                self.rejects.reject(e.reason, str(e), "dmm")
                self._prio.append(encode_frame(self.make_error(payload, [f"{e.reason}: {e}"])))
        return True
