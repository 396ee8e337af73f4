"""A TAK receiver for the tests: UDP (unicast or multicast) and TCP listeners that parse CoT XML events.

Each event is parsed with the standard library's XML parser into a dict (uid, type, how,
times, point, remarks, course/speed); anything that is not a well-formed CoT event is kept
in ``bad``. A TCP stream is split at each ``</event>``, as TAK servers read it.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET


def parse_event(text: str) -> dict:
    ev = ET.fromstring(text)
    if ev.tag != "event":
        raise ValueError(f"not an event: {ev.tag}")
    pt, detail = ev.find("point"), ev.find("detail")
    track = detail.find("track") if detail is not None else None
    remarks = detail.find("remarks") if detail is not None else None
    return {"uid": ev.get("uid"), "type": ev.get("type"), "how": ev.get("how"), "time": ev.get("time"),
            "stale": ev.get("stale"), "lat": float(pt.get("lat")), "lon": float(pt.get("lon")),
            "hae": float(pt.get("hae")), "ce": float(pt.get("ce")), "le": float(pt.get("le")),
            "remarks": remarks.text if remarks is not None else "",
            "course": float(track.get("course")) if track is not None else None,
            "speed": float(track.get("speed")) if track is not None else None, "arrival_ns": time.time_ns()}


class TakReceiver:
    """Listens on UDP (``group``: join that multicast group on 127.0.0.1) and/or TCP; collects events."""

    def __init__(self, udp_port: int | None = None, tcp_port: int | None = None, group: str | None = None,
                 tls=None):
        self.tls = tls  # an ssl.SSLContext (server side): the TCP listener speaks TLS
        self.events: dict[str, list[dict]] = {"udp": [], "tcp": []}
        self.bad: list[str] = []
        self._stop = threading.Event()
        self._threads = []
        if udp_port is not None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("" if group else "127.0.0.1", udp_port))
            if group:
                s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                             struct.pack("4s4s", socket.inet_aton(group), socket.inet_aton("127.0.0.1")))
            s.settimeout(0.2)
            self._udp = s
            self._threads.append(threading.Thread(target=self._udp_loop, daemon=True))
        if tcp_port is not None:
            srv = socket.socket()
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind(("127.0.0.1", tcp_port))
            srv.listen(4)
            srv.settimeout(0.2)
            self._tcp = srv
            self._threads.append(threading.Thread(target=self._tcp_loop, daemon=True))
        for t in self._threads:
            t.start()

    def _keep(self, kind: str, text: str) -> None:
        try:
            self.events[kind].append(parse_event(text))
        except (ET.ParseError, ValueError, TypeError, AttributeError):
            self.bad.append(text)

    def _udp_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self._udp.recvfrom(65536)
            except TimeoutError:
                continue
            self._keep("udp", data.decode())

    def _tcp_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._tcp.accept()
            except TimeoutError:
                continue
            if self.tls is not None:
                try:
                    conn.settimeout(5)
                    conn = self.tls.wrap_socket(conn, server_side=True)
                except OSError:  # ssl.SSLError is an OSError: a client that does not trust us
                    self.bad.append("tls handshake failed")
                    conn.close()
                    continue
            conn.settimeout(0.2)
            buf = b""
            while not self._stop.is_set():
                try:
                    data = conn.recv(65536)
                except TimeoutError:
                    continue
                if not data:
                    break
                buf += data
                while b"</event>" in buf:
                    one, buf = buf.split(b"</event>", 1)
                    self._keep("tcp", (one + b"</event>").decode().strip())
            conn.close()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1)
        for s in (getattr(self, "_udp", None), getattr(self, "_tcp", None)):
            if s is not None:
                s.close()
