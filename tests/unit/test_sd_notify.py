"""systemd notify messages (common.sd_notify) into a real Unix datagram socket."""

import os
import socket

from common.sd_notify import Notifier


class Clock:
    t = 0.0

    def __call__(self):
        return self.t


def test_ready_and_watchdog_pings_at_half_the_period(tmp_path):
    path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.settimeout(1.0)
    clock = Clock()
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())}, clock)
    assert n.enabled and n.watchdog_s == 4.0
    n.ready("up")
    assert srv.recv(256) == b"READY=1\nSTATUS=up"
    n.ping()
    assert srv.recv(256) == b"WATCHDOG=1"
    clock.t = 1.9
    n.ping()  # within half the period: nothing sent
    clock.t = 2.0
    n.ping()
    assert srv.recv(256) == b"WATCHDOG=1"
    srv.settimeout(0.05)
    try:
        srv.recv(256)
        raise AssertionError("a ping too many")
    except TimeoutError:
        pass


def test_outside_systemd_or_for_another_pid_nothing_is_sent():
    assert not Notifier({}).enabled
    assert Notifier({"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}).watchdog_s == 0
    Notifier({}).ping()
    Notifier({}).ready()
