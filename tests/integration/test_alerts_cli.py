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

from tests.conftest import ROOT, free_port, stop_process, uavfuse_cmd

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
