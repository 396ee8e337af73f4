"""A sensor that keeps its liveliness token but stops publishing, against the real fusion
service behind a real router: ``stale`` in the status (and not online), in the alerts'
``degraded`` and in ``uavfuse doctor``; fresh again when it resumes."""

from __future__ import annotations

import os
import subprocess
import time

import numpy as np
import pytest

from common import exitcodes, keys
from common.bus import Bus
from common.codec import decode, encode
from common.config import BusSettings, load_site
from common.messages import Alert
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from tests.conftest import ROOT, SITES, stop_process, uavfuse_cmd
from tests.integration.test_fusion_service import SITE, start_fusion, status, wait_alive

pytestmark = pytest.mark.slow
CAMERAS = ("west-cam1", "east-cam1")
RADAR = "west-radar"


def test_silent_sensor_with_its_token_is_stale_in_status_alerts_and_doctor(router, tmp_path):
    site = load_site(SITES / "demo.toml")
    proc = start_fusion(router, tmp_path / "history.sqlite")
    synth = DetectionSynth(site, np.random.default_rng(13), camera_score=0.9, radar_score=0.8)
    target = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.zeros(3), time.time_ns())
    rooftop = synth.suite.rooftop_of
    try:
        with Bus(BusSettings(connect=[router])) as bus, Bus(BusSettings(connect=[router])) as agents:
            alerts = bus.subscribe(keys.fusion(SITE, "alerts"))
            wait_alive(bus, keys.fusion(SITE, "service"))
            for s in (*CAMERAS, RADAR):  # the "agents" hold their tokens throughout
                agents.declare_presence(keys.presence(SITE, rooftop[s], synth.suite.kind_of[s], s))

            last_radar = [0.0]

            def play(seconds: float, radar: bool) -> None:
                t_end, next_rad = time.monotonic() + seconds, 0.0
                while time.monotonic() < t_end:
                    now = time.time_ns()
                    for cam in CAMERAS:
                        agents.put(keys.detections(SITE, rooftop[cam], "camera", cam),
                                   encode(synth.camera(cam, now, [target])))
                    if radar and time.monotonic() >= next_rad:
                        agents.put(keys.detections(SITE, rooftop[RADAR], "radar", RADAR),
                                   encode(synth.radar(RADAR, now, [target])))
                        last_radar[0] = time.monotonic()
                        next_rad = last_radar[0] + 1 / 1.5
                    time.sleep(0.2)

            play(4.0, radar=True)
            st = status(bus)
            assert RADAR in st["sensors_online"] and st["sensors_stale"] == [], st
            healthy = [decode(r.payload, Alert) for r in alerts.drain()]
            assert healthy and not any(RADAR in a.degraded for a in healthy)
            t_quiet = last_radar[0]  # the radar's last message: it goes silent, its token stays
            stale_after_s = st["stale_after_s"][RADAR]
            seen_stale_s = None
            while time.monotonic() - t_quiet < stale_after_s + 4.0:
                play(0.25, radar=False)
                if seen_stale_s is None and RADAR in status(bus)["sensors_stale"]:
                    seen_stale_s = time.monotonic() - t_quiet
            st = status(bus)
            assert seen_stale_s is not None, st
            assert stale_after_s < seen_stale_s < stale_after_s + 2.0, (seen_stale_s, stale_after_s)
            assert RADAR not in st["sensors_online"] and RADAR not in st["sensors_offline"]
            later = [decode(r.payload, Alert) for r in alerts.drain()]
            assert any(RADAR in a.degraded for a in later), [a.degraded for a in later]
            res = subprocess.run(uavfuse_cmd("doctor", "--site", str(SITES / "demo.toml"), "--connect", router,
                                             "--listen", "0.2"), check=False, cwd=ROOT, capture_output=True,
                                 text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
            assert f"[FAIL] {RADAR}: stale at fusion" in res.stdout, res.stdout
            assert res.returncode == exitcodes.CHECK_FAILED
            play(2.0, radar=True)  # it speaks again
            assert status(bus)["sensors_stale"] == []
    finally:
        out = proc.stdout.read() if stop_process(proc) is not None else ""
    assert "sensor stale" in out and "sensor fresh" in out, out[-3000:]
    print(f"radar stale in fusion status {seen_stale_s:.2f} s after its last message (stale_after {stale_after_s} s)")
