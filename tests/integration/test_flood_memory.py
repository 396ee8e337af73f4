"""Memory under repeated garbage floods: the real fusion service behind a real router, three
rounds of garbage on a rooftop's own key (random bytes, nested msgpack, NaN, wrong schema
versions, well-formed-but-refused messages, then ten 10 MB payloads), RSS read after each
round has settled. The first round may lift RSS once (buffers for the large payloads); later
rounds must not lift it further."""

from __future__ import annotations

import os
import time

import msgpack
import pytest

from common import keys
from common.bus import Bus
from common.config import BusSettings
from tests.integration.test_faults_fusion import _garbage
from tests.integration.test_fusion_service import SITE, start_fusion, status, wait_alive

pytestmark = pytest.mark.slow
ROUNDS, FLOOD_S, SETTLE_S = 3, 4.0, 1.0  # settle: after fusion has counted the round's messages
TOTAL_MAX_MB = 80.0          # RSS after any round stays within start + this (the one-time lift of the big payloads)
LAST_ROUND_MAX_MB = 8.0      # the last round adds at most this: RSS levels off instead of ratcheting


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:"))


def _flood(bus: Bus, seconds: float) -> int:
    cam = keys.detections(SITE, "west", "camera", "west-cam1")
    deep = 1
    for _ in range(500):
        deep = [deep]
    extras = [msgpack.packb(deep), msgpack.packb({"schema_version": 1, "kind": "camera_detections", "x": float("nan")})]
    n, t_end = 0, time.monotonic() + seconds
    while time.monotonic() < t_end:
        bus.put(*_garbage(n, time.time_ns()))
        bus.put(cam, extras[n % 2])
        n += 2
        time.sleep(0.004)
    for _ in range(10):
        bus.put(cam, os.urandom(10 * 2**20))
    return n + 10


def test_repeated_floods_do_not_grow_fusion_memory(router, tmp_path):
    proc = start_fusion(router, tmp_path / "history.sqlite")
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            wait_alive(bus, keys.fusion(SITE, "service"))
            time.sleep(1.0)
            rss = [_rss_mb(proc.pid)]
            sent = status(bus)["counters"].get("messages", 0)
            for _ in range(ROUNDS):
                sent += _flood(bus, FLOOD_S)
                deadline = time.monotonic() + 15.0
                while status(bus)["counters"].get("messages", 0) < sent * 0.99 and time.monotonic() < deadline:
                    time.sleep(0.2)
                time.sleep(SETTLE_S)
                rss.append(_rss_mb(proc.pid))
            st = status(bus)
    finally:
        proc.terminate()
        proc.wait(10)
    print(f"fusion RSS MB start, after each of {ROUNDS} floods: {[round(x, 1) for x in rss]}")
    assert proc.returncode == 0
    assert st["counters"]["messages"] >= sent * 0.99 and st["rejected"].get("too_large", 0) >= 25, st["rejected"]
    assert max(rss) - rss[0] <= TOTAL_MAX_MB, rss
    assert rss[-1] - rss[-2] <= LAST_ROUND_MAX_MB, rss
