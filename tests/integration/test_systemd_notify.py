"""The real fusion service under a systemd-like notify socket: READY=1 once it serves, then
WATCHDOG=1 from its loop every half period, and none while the loop is stopped (SIGSTOP),
which is what makes systemd's WatchdogSec restart a hung service."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time

import pytest

from tests.conftest import ROOT, SITES, stop_process, uavfuse_cmd

pytestmark = pytest.mark.slow


def _messages(sock: socket.socket, seconds: float) -> list[bytes]:
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            out.append(sock.recv(512))
        except TimeoutError:
            break
    return out


def test_fusion_says_ready_and_pings_the_watchdog_from_its_loop(router, tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"}
    proc = subprocess.Popen(uavfuse_cmd("fusion", "--site", str(SITES / "demo.toml"), "--connect", router,
                                        "--history-db", str(tmp_path / "h.sqlite")),
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        sock.settimeout(30.0)
        assert sock.recv(512).startswith(b"READY=1")  # the first message, once it serves
        pings = _messages(sock, 2.2)
        assert 3 <= pings.count(b"WATCHDOG=1") <= 6, pings  # every 0.5 s for a 1 s watchdog
        proc.send_signal(signal.SIGSTOP)
        time.sleep(0.2)
        _messages(sock, 0.1)
        assert _messages(sock, 1.5) == []  # a stopped (hung) loop sends nothing: systemd would restart it
        proc.send_signal(signal.SIGCONT)
        assert b"WATCHDOG=1" in _messages(sock, 2.0)
    finally:
        stop_process(proc)
