"""The radar agent as a real process behind a real Zenoh router, fed synthesised dwells over TCP."""

import json
import os
import subprocess
import time

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode, encode
from common.config import load_site
from common.messages import RadarDetections
from common.sensors import build_radar_geometry
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import TargetState, draw_params
from tests.conftest import ROOT, SITES, assert_stops_on_sigterm, stop_process, uavfuse_cmd

pytestmark = pytest.mark.slow
MODEL = ROOT / "deploy" / "models" / "radar_classifier.onnx"


def _wait(pred, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    return None


def test_agent_publishes_detections_counts_garbage_and_stops_on_sigterm(router):
    site_path = SITES / "demo.toml"
    site = load_site(site_path)
    radar = site.radar("west-radar")
    geom = build_radar_geometry(site, radar)
    name = site.site.name
    proc = subprocess.Popen(uavfuse_cmd("radar", "--site", str(site_path), "--radar", radar.id, "--connect", router),
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        rng = np.random.default_rng(21)
        params = draw_params("quadrotor", rng)
        pos = geom.rae_to_enu(130.0, radar.yaw_rad + 0.1, radar.pitch_rad - 0.05)
        state = TargetState(1, params, 0.0, pos, np.array([4.0, -3.0, 0.5]))
        x = synthesize_dwell(radar, geom, [state], 0.0, rng)
        good = dwell_message(radar, geom, x, time.time_ns(), 5)
        bad = np.frombuffer(good.samples, np.complex64).copy()
        bad[7] = np.nan
        nan_dwell = good.model_copy(update={"samples": bad.tobytes(), "seq": 6})
        with Bus(site.bus.model_copy(update={"connect": [router]})) as bus:
            presence = keys.presence(name, radar.rooftop, "radar", radar.id)
            assert _wait(lambda: bus.alive(presence, timeout_s=1.0), 30), "agent never announced itself"
            inbox = bus.subscribe(keys.detections(name, radar.rooftop, "radar", radar.id))
            frames = keys.frames(name, radar.rooftop, "radar", radar.id)
            bus.put(frames, b"\x93garbage that is not a dwell")
            bus.put(frames, encode(nan_dwell))
            bus.put(frames, encode(good))
            item = inbox.get(30)
            assert item is not None, "no detections arrived"
            msg = decode(item.payload, RadarDetections)
            assert msg.seq == 5 and msg.radar_id == radar.id and msg.rooftop == radar.rooftop
            assert len(msg.detections) >= 1
            det = max(msg.detections, key=lambda d: d.snr_db)
            mid = pos + state.v_enu_mps * radar.waveform.dwell_s / 2
            true_r = float(np.linalg.norm(mid - geom.position_enu_m))
            assert abs(det.range_m - true_r) <= radar.waveform.range_bin_m
            assert np.linalg.norm(np.array(det.p_enu_m) - mid) < 10.0
            assert det.snr_db > radar.detection.microdoppler_min_snr_db
            if MODEL.is_file():
                assert max(det.class_scores, key=det.class_scores.get) == "quadrotor", det.class_scores
            replies = bus.query(keys.status(name, radar.rooftop, "radar", radar.id), timeout_s=5)
            status = json.loads(replies[0].payload)
            assert status["rejected"].get("malformed", 0) + status["rejected"].get("invalid", 0) >= 1
            assert status["rejected"].get("nan_samples") == 1
            assert status["dwells"] == 1 and proc.poll() is None  # carried on after the garbage
        assert_stops_on_sigterm(proc)
    finally:
        stop_process(proc)
        out = proc.stdout.read() if proc.stdout else ""
        print(out[-3000:])
