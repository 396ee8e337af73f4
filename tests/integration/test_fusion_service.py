"""The fusion service as a real process behind a real Zenoh router, fed over TCP.

The test process plays two camera agents and a radar agent (detections made from a
synthetic target through the shared sensor models), plus garbage and impostors.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import msgpack
import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode, encode
from common.config import BusSettings, load_site
from common.messages import Alert
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from tests.conftest import ROOT, SITES, uavfuse_cmd

pytestmark = pytest.mark.slow
SITE = "demo"


def start_fusion(endpoint: str, db) -> subprocess.Popen:
    return subprocess.Popen(uavfuse_cmd("fusion", "--site", str(SITES / "demo.toml"), "--connect", endpoint,
                                        "--history-db", str(db)),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def wait_alive(bus: Bus, key: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if bus.alive(key, timeout_s=0.5):
            return
        time.sleep(0.1)
    raise TimeoutError(f"no liveliness token at {key}")


def status(bus: Bus) -> dict:
    replies = bus.query(keys.fusion(SITE, "status"), timeout_s=3.0)
    assert replies, "no status reply"
    return json.loads(replies[0].payload)


def play(bus: Bus, synth: DetectionSynth, target: SyntheticTarget, duration_s: float) -> None:
    """Publish real-time detections: two cameras at 5 Hz, one radar at 4 Hz."""
    t_end = time.time() + duration_s
    next_cam = next_rad = time.time_ns()
    while time.time() < t_end:
        now = time.time_ns()
        if now >= next_cam:
            for cam in ("west-cam1", "east-cam1"):
                roof = synth.suite.rooftop_of[cam]
                bus.put(keys.detections(SITE, roof, "camera", cam), encode(synth.camera(cam, next_cam, [target])))
            next_cam += 200_000_000
        if now >= next_rad:
            bus.put(keys.detections(SITE, "west", "radar", "west-radar"),
                    encode(synth.radar("west-radar", next_rad, [target])))
            next_rad += 250_000_000
        time.sleep(0.01)


def test_fusion_service_end_to_end(router, tmp_path):
    site = load_site(SITES / "demo.toml")
    db = tmp_path / "history.sqlite"
    proc = start_fusion(router, db)
    synth = DetectionSynth(site, np.random.default_rng(11), camera_score=0.9, radar_score=0.8)
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            alerts = bus.subscribe(keys.fusion(SITE, "alerts"))
            wait_alive(bus, keys.fusion(SITE, "service"))
            # a radar that says hello and then vanishes must be offline within 2 s
            with Bus(BusSettings(connect=[router])) as other:
                other.declare_presence(keys.presence(SITE, "east", "radar", "east-radar"))
                time.sleep(0.8)
                assert "east-radar" not in status(bus)["sensors_offline"]
            gone_at = time.monotonic()
            while "east-radar" not in status(bus)["sensors_offline"]:
                assert time.monotonic() - gone_at < 2.0, "sensor not marked offline within 2 s"
                time.sleep(0.1)

            # garbage and impostors: counted, never fatal
            cam_key = keys.detections(SITE, "west", "camera", "west-cam1")
            bus.put(cam_key, b"\x00\xffnot msgpack")
            bus.put(cam_key, msgpack.packb({"schema_version": 1, "kind": "camera_detections"}))
            bus.put(keys.detections(SITE, "west", "camera", "ghost-cam"),
                    encode(synth.camera("west-cam1", time.time_ns(), []).model_copy(update={"camera_id": "ghost-cam"})))
            bus.put(keys.detections(SITE, "east", "camera", "west-cam1"),
                    encode(synth.camera("west-cam1", time.time_ns(), []).model_copy(update={"rooftop": "east"})))
            bus.put(keys.detections(SITE, "west", "camera", "west-cam2"),
                    encode(synth.camera("west-cam1", time.time_ns(), [])))
            bus.put(cam_key, encode(synth.camera("west-cam1", time.time_ns() + 60 * 10**9, [])))

            target = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([2.0, 0.5, 0.0]),
                                     time.time_ns())
            play(bus, synth, target, 3.0)
            time.sleep(0.8)
            got = [decode(r.payload, Alert) for r in alerts.drain()]
            new = [a for a in got if a.event == "new"]
            assert len(new) == 1, [(a.event, a.label) for a in got]
            a = new[0]
            assert a.label == "quadrotor" and a.confidence >= 0.85
            assert np.linalg.norm(np.array(a.p_enu_m) - target.p_at(a.stamp_ns)) < 2.0
            assert {"west-cam1", "east-cam1", "west-radar"} <= set(a.sensors)
            assert a.published_ns - a.stamp_ns < 2 * 10**9

            st = status(bus)
            rej = st["rejected"]
            assert rej.get("malformed", 0) >= 1 and rej.get("invalid", 0) >= 1
            assert rej.get("unknown_sensor", 0) >= 1 and rej.get("key_mismatch", 0) >= 1
            assert rej.get("rooftop_mismatch", 0) >= 1
            assert rej.get("future_stamp", 0) >= 1
            assert st["counters"]["accepted"] > 20

            hist = bus.query(keys.fusion(SITE, "history") + "?label=quadrotor", timeout_s=3.0)
            stored = [decode(x, Alert) for x in msgpack.unpackb(hist[0].payload, raw=False)]
            assert [s.alert_id for s in stored] == [g.alert_id for g in got]
            assert bus.query(keys.fusion(SITE, "history") + "?label=bird", timeout_s=3.0)[0].payload == b"\x90"
            first_max = max(s.alert_id for s in stored)

            t_term = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=5)
            assert time.monotonic() - t_term < 2.0 and rc == 0

            proc = start_fusion(router, db)  # restart on the same history: ids keep increasing
            wait_alive(bus, keys.fusion(SITE, "service"))
            alerts.drain()
            target2 = SyntheticTarget(2, "helicopter", np.array([90.0, 80.0, 55.0]), np.zeros(3), time.time_ns())
            play(bus, synth, target2, 2.5)
            time.sleep(0.8)
            got2 = [decode(r.payload, Alert) for r in alerts.drain()]
            assert got2 and min(g.alert_id for g in got2) == first_max + 1
            assert any(g.event == "new" and g.label == "helicopter" for g in got2)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
        out = proc.stdout.read() if proc.stdout else ""
        print(out[-4000:])
