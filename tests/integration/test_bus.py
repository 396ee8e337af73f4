"""The bus seam against a real Zenoh router and separate client processes over TCP."""

import os
import signal
import subprocess
import sys
import time

import pytest

from common.bus import Bus, BusUnavailable
from common.config import BusSettings
from tests.conftest import ROOT, free_port, stop_process

PEER = [sys.executable, str(ROOT / "tests" / "integration" / "bus_peer.py")]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _spawn(endpoint, *args):
    return subprocess.Popen([*PEER, endpoint, *args], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True)


def _wait_ready(proc):
    line = proc.stdout.readline()
    assert line.strip() == "ready", line


def test_publish_from_another_process_arrives_in_order(router):
    with Bus(BusSettings(connect=[router])) as bus:
        box = bus.subscribe("uavfuse/t/*/camera/*/detections")
        proc = _spawn(router, "publish", "2000")
        assert proc.wait(30) == 0
        got = []
        deadline = time.monotonic() + 5
        while len(got) < 2000 and time.monotonic() < deadline:
            item = box.get(0.2)
            if item is not None:
                got.append(int.from_bytes(item.payload, "big"))
        assert got == list(range(2000))  # reliable, ordered, nothing lost
        assert box.dropped == 0


def test_liveliness_token_vanishes_within_2s_of_sigkill(router):
    with Bus(BusSettings(connect=[router])) as bus:
        events = bus.watch_presence("uavfuse/t/*/*/*")
        proc = _spawn(router, "token")
        _wait_ready(proc)
        ev = events.get(5)
        assert ev is not None and ev.alive and ev.key == "uavfuse/t/r1/camera/c1"
        deadline = time.monotonic() + 2
        while bus.alive("uavfuse/t/**") != ["uavfuse/t/r1/camera/c1"] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert bus.alive("uavfuse/t/**") == ["uavfuse/t/r1/camera/c1"]
        t0 = time.monotonic()
        proc.kill()
        ev = events.get(5)
        assert ev is not None and not ev.alive
        assert time.monotonic() - t0 < 2.0
        proc.wait()


def test_queryable_in_another_process(router):
    proc = _spawn(router, "token")
    try:
        _wait_ready(proc)
        with Bus(BusSettings(connect=[router])) as bus:
            replies = bus.query("uavfuse/t/r1/camera/c1/status?x=1", timeout_s=3)
            assert [r.payload for r in replies] == [b"ok:x=1"]
    finally:
        proc.terminate()
        proc.wait(5)


def test_client_with_callbacks_exits_within_2s_of_sigterm(router):
    proc = _spawn(router, "token")
    _wait_ready(proc)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(5) == 0
    assert time.monotonic() - t0 < 2.0


def test_router_process_exits_within_2s_of_sigterm():
    from tests.conftest import start_router

    proc = start_router(free_port())
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(5) == 0
    assert time.monotonic() - t0 < 2.0


def test_client_without_router_fails_clearly_after_its_timeout():
    settings = BusSettings(connect=[f"tcp/127.0.0.1:{free_port()}"], connect_timeout_ms=500)
    t0 = time.monotonic()
    with pytest.raises(BusUnavailable, match="cannot open"):
        Bus(settings).open()
    assert time.monotonic() - t0 < 5.0


def test_fanout_publisher_is_not_blocked_by_a_frozen_subscriber(router):
    """A SIGSTOPped subscriber process must not hold up fan-out (DROP) publications."""
    frozen = _spawn(router, "token")  # subscribes to uavfuse/t/**
    _wait_ready(frozen)
    try:
        os.kill(frozen.pid, signal.SIGSTOP)
        with Bus(BusSettings(connect=[router])) as pub, Bus(BusSettings(connect=[router])) as sub:
            box = sub.subscribe("uavfuse/t/fusion/alerts")
            time.sleep(0.5)
            payload = b"x" * 2000  # an alert is ~1 kB
            worst = 0.0
            for i in range(300):  # 200 alerts/s, far above a site's alert rate
                t0 = time.monotonic()
                pub.put("uavfuse/t/fusion/alerts", payload, fanout=True)
                worst = max(worst, time.monotonic() - t0)
                time.sleep(0.005)
            got = 0
            deadline = time.monotonic() + 5
            while got < 300 and time.monotonic() < deadline:
                if box.get(0.2) is not None:
                    got += 1
            assert worst < 0.1, f"a put blocked for {worst:.3f} s"
            assert got == 300
    finally:
        os.kill(frozen.pid, signal.SIGCONT)
        # a peer thawed after its lease expired can take over 5 s to close: kill it if so
        stop_process(frozen)
