"""Duplicates and replays into the real fusion service, through a real router: the same
camera or radar message (same sensor, seq and stamp_ns) sent again is refused and counted
``duplicate``, per sensor in the status, and is never booked."""

from __future__ import annotations

import time

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import encode
from common.config import BusSettings, load_site
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from tests.conftest import SITES, stop_process
from tests.integration.test_fusion_service import SITE, start_fusion, status, wait_alive

pytestmark = pytest.mark.slow


def _wait_messages(bus: Bus, n: int, timeout_s: float = 15.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = status(bus)
        if st["counters"].get("messages", 0) >= n:
            return st
        time.sleep(0.2)
    raise AssertionError(f"fusion received {status(bus)['counters']} of {n} messages")


def test_fusion_refuses_and_counts_duplicates_and_replays(router, tmp_path):
    site = load_site(SITES / "demo.toml")
    proc = start_fusion(router, tmp_path / "history.sqlite")
    synth = DetectionSynth(site, np.random.default_rng(12))
    tgt = [SyntheticTarget(1, "quadrotor", np.array([60.0, 40.0, 40.0]), np.array([2.0, 0.0, 0.0]))]
    k_cam = keys.detections(SITE, "west", "camera", "west-cam1")
    k_rad = keys.detections(SITE, "west", "radar", "west-radar")
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            wait_alive(bus, keys.fusion(SITE, "service"))
            sent = 0
            for _ in range(100):  # routes settle after the token: until the service has counted one
                bus.put(k_cam, encode(synth.camera("west-cam1", time.time_ns(), tgt)))
                sent += 1
                time.sleep(0.1)
                if status(bus)["counters"].get("messages", 0):
                    break
            first = _wait_messages(bus, sent)
            sent = first["counters"]["messages"]
            originals, dups = [], 0
            for k in range(10):
                now = time.time_ns()
                cam = encode(synth.camera("west-cam1", now, tgt))
                rad = encode(synth.radar("west-radar", now, tgt))
                originals.append(cam)
                for key, payload in ((k_cam, cam), (k_cam, cam), (k_rad, rad), (k_rad, rad)):
                    bus.put(key, payload)
                sent += 4
                dups += 2
                time.sleep(0.1)
            bus.put(k_cam, originals[-3])  # a replay of an earlier message, a moment later
            sent += 1
            dups += 1
            st = _wait_messages(bus, sent)
    finally:
        stop_process(proc)
    assert st["rejected"].get("duplicate") == dups, st["rejected"]
    assert st["duplicates"] == {"west-cam1": 11, "west-radar": 10}, st["duplicates"]
    assert st["counters"]["accepted"] + st["rejected_total"] == st["counters"]["messages"] == sent
    assert st["counters"]["accepted"] == sent - dups - sum(v for r, v in st["rejected"].items() if r != "duplicate")
