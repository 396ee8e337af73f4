"""The bus seam against a real Zenoh router and separate client processes over TCP."""

import os
import signal
import subprocess
import sys
import time

import pytest

from common.bus import Bus, BusUnavailable
from common.config import BusSettings
from tests.conftest import ROOT, assert_stops_on_sigterm, free_port, stop_process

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
        try:
            _wait_ready(proc)
            ev = events.get(5)
            assert ev is not None and ev.alive and ev.key == "uavfuse/t/r1/camera/c1"
            # the query is only the precondition (the 2 s bound is on the token's DELETE below); on a
            # loaded 2-core CI machine one liveliness query once took more than 2 s to be answered
            deadline = time.monotonic() + 10
            seen = bus.alive("uavfuse/t/**", timeout_s=1.0)
            while seen != ["uavfuse/t/r1/camera/c1"] and time.monotonic() < deadline:
                time.sleep(0.05)
                seen = bus.alive("uavfuse/t/**", timeout_s=1.0)
            assert seen == ["uavfuse/t/r1/camera/c1"], f"peer running: {proc.poll() is None}"
            t0 = time.monotonic()
            proc.kill()
            ev = events.get(5)
            assert ev is not None and not ev.alive
            assert time.monotonic() - t0 < 2.0
            proc.wait()
        finally:  # a failed assertion must not leave the peer running
            stop_process(proc)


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
    assert_stops_on_sigterm(proc)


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
    with pytest.raises(BusUnavailable, match="no Zenoh router answered"):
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


def _drain_all(stream, n, timeout_s=5.0):
    got, deadline = [], time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got += stream.drain_wait(0.2)
    return got


def test_stream_subscription_gets_everything_in_order_without_callbacks(router):
    with Bus(BusSettings(connect=[router])) as bus:
        stream = bus.subscribe_stream("uavfuse/t/*/camera/*/detections")
        proc = _spawn(router, "publish", "2000")
        assert proc.wait(30) == 0
        got = _drain_all(stream, 2000)
        assert [int.from_bytes(p, "big") for _, p, _ in got] == list(range(2000))
        assert {k for k, _, _ in got} == {"uavfuse/t/r1/camera/c1/detections"}
        assert all(isinstance(t, int) and t > 0 for _, _, t in got) and stream.received == 2000
        assert stream.drain() == []


def test_stream_ring_keeps_the_newest_when_full(router):
    with Bus(BusSettings(connect=[router])) as bus:
        stream = bus.subscribe_stream("uavfuse/t/*/camera/*/detections", capacity=100, lossless=False)
        proc = _spawn(router, "publish", "2000")
        assert proc.wait(30) == 0  # nobody drains meanwhile: the ring overflows
        got = _drain_all(stream, 100, timeout_s=1.0)
        assert [int.from_bytes(p, "big") for _, p, _ in got] == list(range(1900, 2000))


def test_lossless_stream_pushes_back_when_full_and_loses_nothing(router):
    with Bus(BusSettings(connect=[router])) as bus:
        stream = bus.subscribe_stream("uavfuse/t/*/camera/*/detections", capacity=100)
        assert stream.lossless
        proc = _spawn(router, "publish", "2000")
        time.sleep(1.5)  # nobody drains: Zenoh holds the rest back (the ring above kept 100 of 2000)
        got = _drain_all(stream, 2000, timeout_s=10.0)
        assert [int.from_bytes(p, "big") for _, p, _ in got] == list(range(2000))
        assert proc.wait(10) == 0


def test_closing_with_a_full_lossless_stream_does_not_hang(router):
    bus = Bus(BusSettings(connect=[router])).open()
    stream = bus.subscribe_stream("uavfuse/t/*/camera/*/detections", capacity=10)
    proc = _spawn(router, "publish", "2000")
    try:
        assert stream.drain_wait(30.0, limit=1)  # the publisher is up (its start takes seconds under load)
        time.sleep(1.0)  # the FIFO is full again and Zenoh's reader waits on it
        assert len(stream.drain(5)) == 5
        t0 = time.monotonic()
        bus.close()
        assert time.monotonic() - t0 < 2.0
    finally:
        stop_process(proc)


def test_stream_after_close_and_wait_with_nothing_coming(router):
    bus = Bus(BusSettings(connect=[router])).open()
    stream = bus.subscribe_stream("uavfuse/t/**")
    t0 = time.monotonic()
    assert stream.drain_wait(0.1) == []
    assert 0.09 <= time.monotonic() - t0 < 1.0
    bus.close()
    t0 = time.monotonic()
    assert stream.drain() == [] and stream.drain_wait(5.0) == []
    assert time.monotonic() - t0 < 0.5  # a closed bus never waits


def test_client_draining_a_stream_exits_within_2s_of_sigterm(router):
    proc = _spawn(router, "stream")
    _wait_ready(proc)
    pub = _spawn(router, "publish", "20000")  # samples keep arriving while it stops
    try:
        time.sleep(0.7)
        assert_stops_on_sigterm(proc)
    finally:
        stop_process(pub)


def test_router_on_a_taken_port_and_an_unreachable_router_say_so_without_rust_paths(router):
    """Zenoh's 'Timeout! at …/orchestrator.rs:388' reached users of doctor, fusion, sim play."""
    from tests.conftest import uavfuse_cmd

    taken = subprocess.run(uavfuse_cmd("router", "--listen", router), cwd=ROOT, capture_output=True, text=True,
                           timeout=60, check=False)
    assert taken.returncode == 3 and "the port is taken" in taken.stderr and ".rs:" not in taken.stderr, taken.stderr
    doctor = subprocess.run(uavfuse_cmd("doctor", "--site", "deploy/sites/paper.toml", "--connect",
                                        f"tcp/127.0.0.1:{free_port()}"), cwd=ROOT, capture_output=True, text=True,
                            timeout=60, check=False)
    assert doctor.returncode == 3 and "no Zenoh router answered" in doctor.stdout and ".rs:" not in doctor.stdout
