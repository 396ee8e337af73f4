"""``uavfuse alerts`` against a real router and a separate publisher process over TCP.

The publisher (``alerts_fake_fusion``) stands in for the fusion service's alert outputs:
liveliness token, live alerts, history queryable.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT, free_port, start_router, stop_process, uavfuse_cmd

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _fake_fusion(endpoint: str, rate_hz: float, delay_s: float = 0.0) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "tests.integration.alerts_fake_fusion", endpoint, "demo",
                          str(rate_hz), str(delay_s)], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def _alerts(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(uavfuse_cmd("alerts", *args), cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=timeout_s)


def test_since_replays_history_then_live_without_gap_or_duplicate(router):
    fake = _fake_fusion(router, rate_hz=40.0, delay_s=0.4)  # live alerts arrive while history is queried
    try:
        time.sleep(1.5)
        res = _alerts("--connect", router, "--site-name", "demo", "--since", "10m", "--json", "--duration", "2.0")
    finally:
        stop_process(fake)
    assert res.returncode == 0, res.stderr
    ids = [json.loads(line)["alert_id"] for line in res.stdout.splitlines()]
    assert len(ids) > 80, len(ids)  # ~60 from history, ~80 live
    assert len(set(ids)) == len(ids), "duplicate alert"
    assert sorted(ids) == list(range(min(ids), max(ids) + 1)), "gap between history and live"
    assert min(ids) == 0  # history went back to the first alert
    assert ids == sorted(ids)


def test_live_only_starts_now_and_filters(router):
    fake = _fake_fusion(router, rate_hz=40.0)
    try:
        time.sleep(1.0)
        res = _alerts("--connect", router, "--site-name", "demo", "--json", "--duration", "1.5",
                      "--label", "quadrotor", "--min-confidence", "0.65", "--within", "0,0,25")
    finally:
        stop_process(fake)
    assert res.returncode == 0, res.stderr
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    assert rows, res.stderr
    assert min(r["alert_id"] for r in rows) > 10  # no history without --since
    for r in rows:
        assert r["label"] == "quadrotor" and r["confidence"] >= 0.65
        assert (r["p_enu_m"][0] ** 2 + r["p_enu_m"][1] ** 2) ** 0.5 <= 25
        assert r["speed_mps"] == pytest.approx(5.0)


def test_says_when_fusion_is_not_alive(router):
    res = _alerts("--connect", router, "--site-name", "demo", "--json", "--duration", "1.0")
    assert res.returncode == 0
    assert "fusion service" in res.stderr and "not alive" in res.stderr


def test_says_when_router_is_unreachable():
    port = free_port()
    t = time.monotonic()
    res = _alerts("--connect", f"tcp/127.0.0.1:{port}", "--site-name", "demo", "--json")
    assert res.returncode == 3
    assert "cannot reach the Zenoh router" in res.stderr
    assert time.monotonic() - t < 15


def test_sigint_exits_cleanly(router):
    p = subprocess.Popen(uavfuse_cmd("alerts", "--connect", router, "--site-name", "demo", "--json"), cwd=ROOT,
                         env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    p.send_signal(2)
    t = time.monotonic()
    p.wait(5)
    assert p.returncode == 0 and time.monotonic() - t < 2.5


@pytest.mark.slow
def test_with_the_real_fusion_service(router, tmp_path):
    """The real fusion service fed detections over TCP; the CLI's replay + live equals its history."""
    import threading

    import msgpack
    import numpy as np

    from common import keys
    from common.bus import Bus
    from common.codec import decode, encode
    from common.config import BusSettings, load_site
    from common.messages import Alert
    from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
    from tests.conftest import SITES

    site = load_site(SITES / "demo.toml")
    fusion = subprocess.Popen(uavfuse_cmd("fusion", "--site", str(SITES / "demo.toml"), "--connect", router,
                                          "--history-db", str(tmp_path / "h.sqlite")), cwd=ROOT, env=ENV,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    synth = DetectionSynth(site, np.random.default_rng(3), camera_score=0.9, radar_score=0.8)
    t0 = time.time_ns()
    targets = [SyntheticTarget(i + 1, cls, np.array(p0), np.array(v), t0) for i, (cls, p0, v) in enumerate([
        ("quadrotor", [80.0, 60.0, 50.0], [3.0, 1.0, 0.0]), ("helicopter", [120.0, 90.0, 55.0], [-2.0, 0.5, 0.0]),
        ("bird", [100.0, 40.0, 45.0], [0.0, 4.0, 0.0])])]
    stop = threading.Event()

    def feed(bus):
        next_cam = next_rad = time.time_ns()
        while not stop.is_set():
            now = time.time_ns()
            if now >= next_cam:
                for cam in ("west-cam1", "west-cam2", "east-cam1", "north-cam1"):
                    bus.put(keys.detections("demo", synth.suite.rooftop_of[cam], "camera", cam),
                            encode(synth.camera(cam, next_cam, targets)))
                next_cam += 200_000_000
            if now >= next_rad:
                for rad in ("west-radar", "east-radar"):
                    bus.put(keys.detections("demo", synth.suite.rooftop_of[rad], "radar", rad),
                            encode(synth.radar(rad, next_rad, targets)))
                next_rad += 250_000_000
            time.sleep(0.01)

    try:
        with Bus(BusSettings(connect=[router])) as bus:
            deadline = time.monotonic() + 30
            while not bus.alive(keys.fusion("demo", "service"), timeout_s=0.5):
                assert time.monotonic() < deadline, "fusion never came up"
            th = threading.Thread(target=feed, args=(bus,), daemon=True)
            th.start()
            time.sleep(4.0)  # alerts accumulate in the history
            res = _alerts("--connect", router, "--site-name", "demo", "--since", "10m", "--json", "--duration", "3.0")
            stop.set()
            th.join()
            replies = bus.query(keys.fusion("demo", "history"), timeout_s=5.0)
            history = [decode(b, Alert) for b in msgpack.unpackb(replies[0].payload)]
    finally:
        stop_process(fusion)
    assert res.returncode == 0, res.stderr
    got = [json.loads(line) for line in res.stdout.splitlines()]
    ids = [a["alert_id"] for a in got]
    assert len(ids) >= 6 and len(set(ids)) == len(ids)
    hist_ids = sorted(a.alert_id for a in history)
    assert sorted(ids) == [i for i in hist_ids if i <= max(ids)]  # history + live, nothing missing
    assert {a["label"] for a in got} >= {"quadrotor"}


def test_a_live_fusion_is_not_reported_missing_at_start(router):
    """The liveliness query right after subscribing came back empty: every start said "not
    alive", then "is back"."""
    fake = _fake_fusion(router, rate_hz=5.0)
    try:
        time.sleep(1.0)
        runs = [_alerts("--connect", router, "--site-name", "demo", "--json", "--duration", "1.0") for _ in range(2)]
    finally:
        stop_process(fake)
    for res in runs:
        assert res.returncode == 0 and "not alive" not in res.stderr and "is back" not in res.stderr, res.stderr


def test_a_router_that_goes_down_is_reported_as_the_router():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = start_router(port)
    fake = _fake_fusion(endpoint, rate_hz=5.0)
    try:
        cli = subprocess.Popen(uavfuse_cmd("alerts", "--connect", endpoint, "--site-name", "demo", "--json",
                                           "--duration", "5"), cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        time.sleep(3.0)
        stop_process(router)
        _out, err = cli.communicate(timeout=30)
    finally:
        stop_process(fake)
        stop_process(router)
    assert cli.returncode == 0
    assert "lost the Zenoh router at " + endpoint in err and "went away" not in err, err
