"""``uavfuse sapient in`` with a third-party SAPIENT sensor node written from the standard (its own process and
framing, real TCP), a real router and the real fusion service: the node's DetectionReports become the site
radar's detections and are fused with two cameras into one track at the true position; every bad message
gets a SAPIENT Error with its reason and the connection carries on; an unknown node is refused."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode
from common.config import BusSettings, load_site
from common.messages import TrackList
from services.evaluation.synthetic import SyntheticTarget
from tests.conftest import ROOT, SITES, free_port, stop_process, wait_port
from tests.integration.sapient_support import (
    ENV,
    Player,
    read_jsonl,
    start,
    start_fusion,
    wait_alive,
)

pytestmark = pytest.mark.slow
NODE = "3b0f1e9a-5c2d-4e8f-9a1b-7c6d5e4f3a21"
STRANGER = "9e8d7c6b-5a49-4382-b1a0-f9e8d7c6b5a4"


def node(port: int, node_id: str, out, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tests.integration.sapient_node", "--port", str(port),
                             "--node-id", node_id, "--out", str(out), *extra], cwd=ROOT, env=ENV)


def test_third_party_node_detections_are_fused_and_bad_messages_get_errors(router, tmp_path):
    site = load_site(SITES / "demo.toml")
    port = free_port()
    fusion = start_fusion(router, tmp_path / "history.sqlite")
    dmm = start("sapient", "in", "--site", str(SITES / "demo.toml"), "--connect", router,
                "--listen", f"127.0.0.1:{port}", "--sensor", f"{NODE}=east-radar")
    wait_port(port, 30)
    t0 = time.time_ns()
    target = SyntheticTarget(1, "quadrotor", np.array([95.0, 65.0, 60.0]), np.array([1.5, 0.5, 0.0]), t0)
    tracks = []
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            sub = bus.subscribe(keys.fusion("demo", "tracks"))
            dets = bus.subscribe(keys.detections("demo", "east", "radar", "east-radar"))
            wait_alive(bus, keys.fusion("demo", "service"))
            stranger = node(port, STRANGER, tmp_path / "stranger.jsonl", "--duration", "1")
            third = node(port, NODE, tmp_path / "node.jsonl", "--duration", "9", "--bad", "--t0-ns", str(t0))
            player = Player(router, site, [target], duration_s=9.0, radars=())  # cameras only: the radar is the node
            player.start()
            player.join(30)
            assert third.wait(20) == 0 and stranger.wait(20) == 0
            time.sleep(0.5)
            tracks = [t for r in sub.drain() for t in decode(r.payload, TrackList).tracks]
            published = dets.drain()
            status = json.loads(bus.query(keys.interop("demo", "sapient-in", "status"), 5)[0].payload)
            fstatus = json.loads(bus.query(keys.fusion("demo", "status"), 5)[0].payload)
        dmm.send_signal(signal.SIGTERM)
        t_stop = time.monotonic()
        rc = dmm.wait(10)
        took = time.monotonic() - t_stop
    finally:
        for p in (dmm, fusion):
            stop_process(p)
    assert rc == 0 and took < 2.0
    got = read_jsonl(tmp_path / "node.jsonl")
    assert got[0]["kind"] == "registration_ack" and got[0]["acceptance"]
    errors = [r["errors"][0] for r in got if r["kind"] == "error"]
    assert len(errors) == 5, errors
    for reason in ("malformed", "missing_mandatory: object_id", "unexpected", "bad_id", "invalid"):
        assert any(e.startswith(reason.split(":")[0]) and reason.split(": ")[-1] in e for e in errors), (reason, errors)
    refused = read_jsonl(tmp_path / "stranger.jsonl")
    assert refused[0]["kind"] == "registration_ack" and not refused[0]["acceptance"]
    assert "not a sensor of site demo" in refused[0]["reasons"][0]
    assert status["counters"]["detection_reports"] >= 25 and status["counters"]["errors_sent"] >= 5
    assert len(published) >= 25  # one RadarDetections per report (one object per scan here)
    fused = [t for t in tracks if t.state == "confirmed" and t.p_enu_m is not None and "east-radar" in t.sensors]
    assert fused, {tuple(t.sensors) for t in tracks}
    together = [t for t in fused if {"west-cam1", "east-cam1"} & set(t.sensors)]  # windows fused with a camera
    # one object, one track: the node's radar windows, the camera windows and the windows with both
    ids = {t.track_id for t in tracks if t.state == "confirmed" and t.p_enu_m is not None}
    assert together and len(ids) == 1, (len(together), len(fused), ids, fstatus["late"], fstatus["rejected"])
    err = [np.linalg.norm(np.asarray(t.p_enu_m) - target.p_at(t.stamp_ns)) for t in fused]
    assert np.median(err) < 3.0, np.median(err)
