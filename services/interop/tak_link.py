"""TAK transports for CoT XML: UDP (unicast or multicast) and TCP or TLS streams, none of which block the caller.

Endpoints are written ``udp://HOST:PORT`` (multicast when HOST is 224.0.0.0/4, e.g. TAK's
SA group ``udp://239.2.3.1:6969``), ``tcp://HOST:PORT`` (a TAK server's plain streaming
input, 8087 by default) and ``tls://HOST:PORT`` (its TLS input, 8089; ``ca``/``cert``/``key``
files as the server wants). :class:`UdpSender` sends each event as one datagram from a
non-blocking socket (a full socket buffer drops the event, counted). :class:`StreamSender`
has a worker thread that connects, reconnects with backoff (0.1 s doubling to 2 s) and writes
the events queued by :meth:`send` (bounded, oldest dropped and counted); on a stream, events
are simply concatenated, as TAK servers read them.
"""

from __future__ import annotations

import collections
import ipaddress
import logging
import socket
import ssl
import threading
from collections import Counter
from dataclasses import dataclass

from common.logs import kv

__all__ = ["StreamSender", "TakEndpoint", "UdpSender", "make_sender", "parse_tak_endpoint"]

log = logging.getLogger("uavfuse.cot.link")


@dataclass(frozen=True)
class TakEndpoint:
    scheme: str  # udp | tcp | tls
    host: str
    port: int

    @property
    def multicast(self) -> bool:
        try:
            return self.scheme == "udp" and ipaddress.ip_address(self.host).is_multicast
        except ValueError:
            return False

    def __str__(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"


def parse_tak_endpoint(text: str) -> TakEndpoint:
    """``udp|tcp|tls://HOST:PORT`` -> :class:`TakEndpoint`; ValueError with the reason otherwise."""
    scheme, sep, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if not sep or scheme not in ("udp", "tcp", "tls") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"TAK endpoint must be udp://HOST:PORT, tcp://HOST:PORT or tls://HOST:PORT, got {text!r}")
    return TakEndpoint(scheme, host.strip("[]"), int(port))


class UdpSender:
    """One datagram per event; multicast with TTL ``ttl`` out of ``interface`` (an IPv4 address; default: the system's)."""

    def __init__(self, ep: TakEndpoint, interface: str | None = None, ttl: int = 1):
        self.ep, self.counts = ep, Counter()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if ep.multicast:
            self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
            if interface:
                self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(interface))
        self.sock.setblocking(False)

    def send(self, events: list[bytes]) -> None:
        for ev in events:
            try:
                self.sock.sendto(ev, (self.ep.host, self.ep.port))
                self.counts["sent"] += 1
            except (BlockingIOError, OSError) as e:
                self.counts["dropped"] += 1
                if self.counts["dropped"] in (1, 100) or self.counts["dropped"] % 10000 == 0:
                    log.warning("CoT datagram not sent %s", kv(endpoint=self.ep, error=e, dropped=self.counts["dropped"]))

    def start(self) -> UdpSender:
        return self

    def stop(self) -> None:
        self.sock.close()

    @property
    def connected(self) -> bool:
        return True


class StreamSender:
    """A TCP (or TLS) stream to a TAK server, kept up by a worker thread."""

    def __init__(self, ep: TakEndpoint, capacity: int = 4096, tls: ssl.SSLContext | None = None,
                 backoff_initial_s: float = 0.1, backoff_max_s: float = 2.0):
        self.ep, self.tls, self.capacity = ep, tls, capacity
        self.backoff_initial_s, self.backoff_max_s = backoff_initial_s, backoff_max_s
        self._q: collections.deque[bytes] = collections.deque(maxlen=capacity)
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"cot-{ep.scheme}", daemon=True)
        self.counts = Counter()
        self._up = False

    @property
    def connected(self) -> bool:
        return self._up

    def send(self, events: list[bytes]) -> None:
        with self._cv:
            over = len(self._q) + len(events) - self.capacity
            if over > 0:
                self.counts["dropped"] += over
            self._q.extend(events)
            self._cv.notify()

    def start(self) -> StreamSender:
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 0.5) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify()
        self._thread.join(timeout_s)

    def _connect(self) -> socket.socket:
        sock = socket.create_connection((self.ep.host, self.ep.port), timeout=2.0)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self.tls is not None:
            sock = self.tls.wrap_socket(sock, server_hostname=self.ep.host)
        return sock

    def _run(self) -> None:
        backoff = self.backoff_initial_s
        while not self._stop.is_set():
            try:
                sock = self._connect()
            except OSError as e:
                self.counts["connect_failures"] += 1
                if self.counts["connect_failures"] in (1, 10) or self.counts["connect_failures"] % 100 == 0:
                    log.warning("TAK endpoint unreachable %s", kv(endpoint=self.ep, error=e))
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.backoff_max_s)
                continue
            self.counts["connects"] += 1
            self._up, backoff = True, self.backoff_initial_s
            log.info("TAK endpoint connected %s", kv(endpoint=self.ep))
            try:
                while not self._stop.is_set():
                    with self._cv:
                        if not self._q:
                            self._cv.wait(0.5)
                        batch = list(self._q)
                        self._q.clear()
                    if batch:
                        sock.sendall(b"".join(batch))
                        self.counts["sent"] += len(batch)
            except OSError as e:
                self.counts["link_errors"] += 1
                log.warning("TAK stream lost %s", kv(endpoint=self.ep, error=e))
            finally:
                self._up = False
                try:
                    sock.close()
                except OSError:
                    pass


def make_sender(ep: TakEndpoint, interface: str | None = None, ca: str | None = None, cert: str | None = None,
                key: str | None = None, capacity: int = 4096):
    """The sender for an endpoint (TLS context from the CA and the client pair for ``tls://``)."""
    if ep.scheme == "udp":
        return UdpSender(ep, interface)
    ctx = None
    if ep.scheme == "tls":
        ctx = ssl.create_default_context(cafile=ca)
        if cert:
            ctx.load_cert_chain(cert, key)
    return StreamSender(ep, capacity, ctx)
