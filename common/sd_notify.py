"""systemd readiness and watchdog (``Type=notify``, ``WatchdogSec=``) without a dependency.

Under a unit with ``Type=notify`` systemd sets ``$NOTIFY_SOCKET`` (a Unix datagram socket,
``@`` for the abstract namespace); ``WatchdogSec=`` adds ``$WATCHDOG_USEC`` (and
``$WATCHDOG_PID``). A service calls :meth:`Notifier.ready` once it serves, and
:meth:`Notifier.ping` from its main loop: the ping goes out at most every half watchdog
period, so a loop that hangs (a stuck detector, a deadlock) stops pinging and systemd kills
and restarts the process. Outside systemd every call does nothing.
"""

from __future__ import annotations

import os
import socket
import time

__all__ = ["Notifier"]


class Notifier:
    """Messages to systemd's notify socket; all no-ops when there is none."""

    def __init__(self, environ: dict | None = None, clock=time.monotonic):
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
        pid = env.get("WATCHDOG_PID")
        usec = env.get("WATCHDOG_USEC", "")
        mine = pid is None or pid == str(os.getpid())
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and mine else 0.0
        self._clock = clock
        self._next_ping = 0.0
        self._sock = None
        if self._addr:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, text: str) -> bool:
        """Send one notify message (``KEY=value`` lines); False when not sent (no socket, full)."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto(text.encode(), self._addr)
        except OSError:
            return False
        return True

    def ready(self, status: str = "") -> None:
        self.send("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def stopping(self) -> None:
        self.send("STOPPING=1")

    def ping(self) -> None:
        """``WATCHDOG=1`` when half the watchdog period has passed since the last one."""
        if not self.watchdog_s or self._sock is None:
            return
        now = self._clock()
        if now >= self._next_ping:
            self._next_ping = now + self.watchdog_s / 2
            self.send("WATCHDOG=1")
