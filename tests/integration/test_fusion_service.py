"""The fusion service as a real process behind a real Zenoh router, fed over TCP.

The test process plays two camera agents and a radar agent (detections made from a
synthetic target through the shared sensor models), plus garbage and impostors.
"""

from __future__ import annotations

import json
import os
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
from tests.conftest import (
    ROOT,
    SITES,
    assert_stops_on_sigterm,
    stop_process,
    uavfuse_cmd,
    wait_alive,
)

pytestmark = pytest.mark.slow
SITE = "demo"


def start_fusion(endpoint: str, db) -> subprocess.Popen:
    return subprocess.Popen(uavfuse_cmd("fusion", "--site", str(SITES / "demo.toml"), "--connect", endpoint,
                                        "--history-db", str(db)),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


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

            assert_stops_on_sigterm(proc)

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
        stop_process(proc)
        out = proc.stdout.read() if proc.stdout else ""
        print(out[-4000:])


def test_a_sensor_flooding_far_over_its_rate_is_capped_counted_and_stop_stays_prompt(router, tmp_path):
    """west-cam1 (configured 5 fps) sends ~2,000 msgs/s while the others keep their rates.

    The service takes every message in (received = rejected + late + booked), keeps per
    window only what west-cam1's configured rate allows (``over_rate`` counts the rest, in
    the status), still tracks the target, and stops within 2 s of SIGTERM mid-flood.
    """
    site = load_site(SITES / "demo.toml")
    proc = start_fusion(router, tmp_path / "history.sqlite")
    synth = DetectionSynth(site, np.random.default_rng(12), camera_score=0.9, radar_score=0.8)
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            alerts = bus.subscribe(keys.fusion(SITE, "alerts"))
            wait_alive(bus, keys.fusion(SITE, "service"))
            target = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.zeros(3), time.time_ns())
            flood_key = keys.detections(SITE, "west", "camera", "west-cam1")
            other_key = keys.detections(SITE, "east", "camera", "east-cam1")
            radar_key = keys.detections(SITE, "west", "radar", "west-radar")
            sent = seq = 0
            t_end = time.time() + 3.0
            next_other = time.time_ns()
            while time.time() < t_end:
                now = time.time_ns()
                msg = synth.camera("west-cam1", now, [target])
                for _ in range(20):  # 20 messages per frame (each its own seq, so no duplicate): far over 5 fps
                    bus.put(flood_key, encode(msg.model_copy(update={"seq": seq})))
                    sent += 1
                    seq += 1
                if now >= next_other:
                    bus.put(other_key, encode(synth.camera("east-cam1", next_other, [target])))
                    bus.put(radar_key, encode(synth.radar("west-radar", next_other, [target])))
                    next_other += 200_000_000
                time.sleep(0.01)
            deadline = time.monotonic() + 10
            while True:
                st = status(bus)
                if st["pending_in_windows"] == 0 and st["counters"].get("messages", 0) >= sent or \
                        time.monotonic() > deadline:
                    break
                time.sleep(0.3)
            c = st["counters"]
            booked = c["accepted"]
            assert c["messages"] == booked + st["rejected_total"]  # every message accounted for
            assert booked == st["fused_messages"] + st["over_rate_total"] + st["pending_in_windows"]
            cap = st["max_per_window"]["west-cam1"]
            assert cap == 2
            # ~3 s: at most 20 windows of 0.2 s; a flood message refused as late (a loaded machine)
            # is in neither book: it is counted in `late`
            booked_flood = sent - st["late"].get("west-cam1", 0)
            assert booked_flood - cap * 20 <= st["over_rate"]["west-cam1"] < sent, (sent, st["late"], st["over_rate"])
            assert st["over_rate"].get("east-cam1", 0) == 0 and st["inbox_dropped"] == 0
            got = [decode(r.payload, Alert) for r in alerts.drain()]
            assert any(a.event == "new" and a.label == "quadrotor" for a in got), [(a.event, a.label) for a in got]

            payload = encode(msg)
            for _ in range(3000):  # flood again (duplicates now: refused, counted), and stop the service mid-flood
                bus.put(flood_key, payload)
            assert_stops_on_sigterm(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
