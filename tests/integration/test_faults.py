"""Faults with real processes on the bus alone (issue 8): kill, freeze, router loss, stalls.

Every party is a separate OS process talking over loopback TCP through a real router
process (``uavfuse router``). The peer processes are this file run as a script
(``python tests/integration/test_faults.py ROLE …``): they print ``ready`` once set up and
stop cleanly on SIGTERM. Measured figures are printed (``pytest -s``) and written to
``RELIABILITY.md`` by hand from the last run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

if __name__ == "__main__":  # run as a peer process: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import pytest

from common.bus import Bus
from common.config import BusSettings
from tests.conftest import ROOT, free_port, start_router, stop_process

SELF = [sys.executable, str(Path(__file__).resolve())]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
TOKEN = "uavfuse/f/r1/camera/c1"
LEASE_MS = 3000


def _settings(endpoint: str, **kw) -> BusSettings:
    return BusSettings(connect=[endpoint], lease_ms=LEASE_MS, **kw)


# -- peer roles (run in a child process) --------------------------------------------------

def _peer(argv: list[str]) -> int:
    """ROLE ENDPOINT [ARGS]: token | pub KEY HZ | sub KEY (reports latencies on SIGTERM)."""
    from common.bus import stop_event_on_signals

    role, endpoint, rest = argv[0], argv[1], argv[2:]
    stop = stop_event_on_signals()
    with Bus(_settings(endpoint, connect_timeout_ms=-1)) as bus:
        if role == "token":
            bus.declare_presence(TOKEN)
            print("ready", flush=True)
            stop.wait()
        elif role == "pub":  # a counter with its send time, for loss and reconnect checks
            key, period_s = rest[0], 1.0 / float(rest[1])
            bus.declare_presence(TOKEN)
            print("ready", flush=True)
            i = 0
            while not stop.wait(period_s):
                bus.put(key, json.dumps({"i": i, "sent_ns": time.time_ns()}).encode())
                i += 1
        elif role == "sub":  # measures delivery latency of every sample (same host clock)
            box = bus.subscribe(rest[0])
            print("ready", flush=True)
            lat_ms = []
            while not stop.is_set():
                item = box.get(0.1)
                if item is not None:
                    lat_ms.append((item.arrival_ns - int.from_bytes(item.payload[:8], "big")) / 1e6)
            print(json.dumps({"n": len(lat_ms), "max_ms": max(lat_ms, default=None),
                              "p99_ms": sorted(lat_ms)[int(0.99 * (len(lat_ms) - 1))] if lat_ms else None}),
                  flush=True)
        else:
            return 2
    return 0


def _spawn(role: str, endpoint: str, *args: str) -> subprocess.Popen:
    proc = subprocess.Popen([*SELF, role, endpoint, *args], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.strip() == "ready", f"peer {role} did not start: {line!r}"
    return proc


def _wait_event(inbox, alive: bool, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ev = inbox.get(0.02)
        if ev is not None and ev.key == TOKEN and ev.alive == alive:
            return ev
    return None


# -- liveliness -------------------------------------------------------------------------------

def test_sigkill_of_a_token_holder_is_seen_within_2s(router):
    with Bus(_settings(router)) as bus:
        events = bus.watch_presence("uavfuse/f/*/*/*")
        peer = _spawn("token", router)
        assert _wait_event(events, True, 5) is not None
        t0 = time.time_ns()
        peer.kill()
        ev = _wait_event(events, False, 5)
        peer.wait()
        assert ev is not None, "token never went away"
        gone_s = (ev.arrival_ns - t0) / 1e9
        print(f"\nSIGKILL -> token gone in {gone_s * 1e3:.1f} ms")
        assert gone_s < 2.0


def test_sigstop_of_a_token_holder_is_seen_within_the_lease(router):
    with Bus(_settings(router)) as bus:
        events = bus.watch_presence("uavfuse/f/*/*/*")
        peer = _spawn("token", router)
        try:
            assert _wait_event(events, True, 5) is not None
            t0 = time.time_ns()
            os.kill(peer.pid, signal.SIGSTOP)
            ev = _wait_event(events, False, LEASE_MS / 1e3 + 3)
            assert ev is not None, "a frozen agent was never declared gone"
            gone_s = (ev.arrival_ns - t0) / 1e9
            print(f"\nSIGSTOP -> token gone in {gone_s:.2f} s (lease {LEASE_MS} ms)")
            # within the configured lease (measured: 3.00 s every time; margin for a loaded 2-core box)
            assert gone_s <= LEASE_MS / 1e3 + 0.25
        finally:
            os.kill(peer.pid, signal.SIGCONT)
            stop_process(peer)


# -- router loss ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_router_restart_clients_reconnect_and_resume_within_5s():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = start_router(port)
    pub = None
    try:
        pub = _spawn("pub", endpoint, "uavfuse/f/r1/camera/c1/detections", "50")
        with Bus(_settings(endpoint)) as bus:
            box = bus.subscribe("uavfuse/f/*/camera/*/detections")
            events = bus.watch_presence("uavfuse/f/*/*/*")
            assert _wait_event(events, True, 5) is not None
            assert box.get(3) is not None
            router.kill()
            router.wait()
            assert _wait_event(events, False, 5) is not None  # the token goes with the router
            time.sleep(1.0)  # an outage: puts made now are lost without error
            box.drain()
            router = start_router(port)  # returns once the port accepts connections
            back_ns = time.time_ns()
            ev = _wait_event(events, True, 10)
            sample = None
            deadline = time.monotonic() + 10
            while sample is None and time.monotonic() < deadline:
                item = box.get(0.02)
                if item is not None and json.loads(item.payload)["sent_ns"] > back_ns:
                    sample = item
            assert ev is not None, "the token did not come back"
            assert sample is not None, "the subscription did not resume"
            token_s, data_s = (ev.arrival_ns - back_ns) / 1e9, (sample.arrival_ns - back_ns) / 1e9
            print(f"\nrouter back -> token back in {token_s:.2f} s, data flowing in {data_s:.2f} s")
            assert token_s < 5.0 and data_s < 5.0
    finally:
        if pub is not None:
            stop_process(pub)
        stop_process(router)


# -- stalled consumers -------------------------------------------------------------------------------

@pytest.mark.slow
def test_frozen_alert_subscriber_does_not_delay_other_subscribers(router):
    """A SIGSTOPped alerts consumer; alerts (fanout=True) to a healthy one stay within 100 ms."""
    key = "uavfuse/f/fusion/alerts"
    frozen = _spawn("sub", router, key)
    healthy = _spawn("sub", router, key)
    try:
        os.kill(frozen.pid, signal.SIGSTOP)
        with Bus(_settings(router)) as bus:
            time.sleep(0.5)
            pad = b"a" * 2_000  # 2 kB (below the 3 kB shared-memory threshold, so it goes over TCP)
            worst_put_s, n = 0.0, 0
            t_end = time.monotonic() + 4.0
            while time.monotonic() < t_end:
                t0 = time.monotonic()
                bus.put(key, time.time_ns().to_bytes(8, "big") + pad, fanout=True)
                worst_put_s = max(worst_put_s, time.monotonic() - t0)
                n += 1
                time.sleep(0.001)  # ~700/s here: the frozen link's socket and queues fill within the run
        healthy.send_signal(signal.SIGTERM)
        out, _ = healthy.communicate(timeout=10)
        stats = json.loads(out.strip().splitlines()[-1])
        print(f"\nfrozen subscriber: {n} alerts, healthy got {stats['n']}, latency max {stats['max_ms']:.1f} ms"
              f" p99 {stats['p99_ms']:.1f} ms, slowest put {worst_put_s * 1e3:.1f} ms")
        assert stats["n"] == n, "the healthy subscriber lost alerts"
        assert stats["max_ms"] < 100.0
        assert worst_put_s < 0.1
    finally:
        os.kill(frozen.pid, signal.SIGCONT)
        stop_process(frozen)
        stop_process(healthy)


def test_slow_subscription_does_not_starve_the_others_in_a_process(router):
    """One inbox never drained (a stuck worker) while another in the same session keeps up."""
    pub_fast = _spawn("pub", router, "uavfuse/f/r1/camera/c1/detections", "200")
    pub_slow = _spawn("pub", router, "uavfuse/f/r1/camera/c1/frames", "200")
    try:
        with Bus(_settings(router)) as bus:
            slow = bus.subscribe("uavfuse/f/*/camera/*/frames", capacity=64)  # nobody drains it
            fast = bus.subscribe("uavfuse/f/*/camera/*/detections")
            got, lat_ms, t0 = [], [], time.monotonic()
            while time.monotonic() - t0 < 3.0:
                item = fast.get(0.1)
                if item is not None:
                    msg = json.loads(item.payload)
                    got.append(msg["i"])
                    lat_ms.append((item.arrival_ns - msg["sent_ns"]) / 1e6)
            lat_ms = lat_ms[len(lat_ms) // 5:]  # after the slow inbox has filled
            print(f"\nslow inbox: {slow.received} received, {slow.dropped} dropped; fast: {len(got) / 3:.0f}/s, "
                  f"latency max {max(lat_ms):.1f} ms")
            assert slow.dropped > 0  # the stuck one really overflowed …
            assert got == list(range(got[0], got[0] + len(got)))  # … the other lost nothing …
            assert max(lat_ms) < 100.0  # … and was not held up
    finally:
        stop_process(pub_fast)
        stop_process(pub_slow)


if __name__ == "__main__":
    sys.exit(_peer(sys.argv[1:]))
