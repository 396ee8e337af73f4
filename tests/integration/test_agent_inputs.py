"""Agents whose input does not flow, as real processes behind a real router: a camera source
that cannot be opened at start is exit 4; an input that stops is in the agent's status and
makes ``uavfuse doctor`` fail (not just a liveliness token)."""

from __future__ import annotations

import json
import os
import subprocess
import time

import numpy as np
import pytest

from common import exitcodes, keys
from common.bus import Bus
from common.codec import encode
from common.config import load_site
from common.sensors import build_radar_geometry
from simulators.radar_echo import dwell_message, synthesize_dwell
from tests.conftest import ROOT, SITES, stop_process, uavfuse_cmd

pytestmark = pytest.mark.slow
SITE = SITES / "demo.toml"
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _status(bus: Bus, key: str, timeout_s: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        replies = bus.query(key, timeout_s=1.0)
        if replies:
            return json.loads(replies[0].payload)
        time.sleep(0.2)
    raise AssertionError(f"no status reply on {key}")


def test_camera_device_that_does_not_exist_is_exit_4(router):
    site = load_site(SITE)
    t0 = time.monotonic()
    res = subprocess.run(uavfuse_cmd("camera", "--site", str(SITE), "--camera", site.cameras[0].id,
                                     "--connect", router, "--source", "device:7"),
                         check=False, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert res.returncode == exitcodes.INPUT_UNAVAILABLE, res.stderr[-2000:]
    assert "source unavailable" in res.stderr and "camera agent up" not in res.stderr
    print(f"device:7 -> exit {res.returncode} after {time.monotonic() - t0:.1f} s")


def test_input_that_stops_is_in_status_and_fails_doctor(router):
    site = load_site(SITE)
    name, cam, radar = site.site.name, site.cameras[0], site.radars[0]
    procs = [subprocess.Popen(uavfuse_cmd("camera", "--site", str(SITE), "--camera", cam.id, "--connect", router),
                              cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True),
             subprocess.Popen(uavfuse_cmd("radar", "--site", str(SITE), "--radar", radar.id, "--connect", router),
                              cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)]
    geom = build_radar_geometry(site, radar)
    dwell = encode(dwell_message(radar, geom, synthesize_dwell(radar, geom, [], 0.0, np.random.default_rng(5)),
                                 time.time_ns(), 0))
    k_radar = keys.status(name, radar.rooftop, "radar", radar.id)
    try:
        with Bus(site.bus.model_copy(update={"connect": [router]})) as bus:
            st = _status(bus, k_radar)
            for _ in range(50):  # routes settle after the token: send until the agent has one
                bus.put(keys.frames(name, radar.rooftop, "radar", radar.id), dwell)
                time.sleep(0.2)
                st = _status(bus, k_radar)
                if st["input"]["inputs"]:
                    break
            assert st["input"]["inputs"] >= 1 and not st["input"]["stalled"], st["input"]
            t_last = time.monotonic()
            while not (st := _status(bus, k_radar))["input"]["stalled"]:
                assert time.monotonic() - t_last < 10.0, st["input"]
                time.sleep(0.1)
            stalled_after_s = st["input"]["frame_age_s"]  # on the agent's clock, at the first stalled reply
            assert st["input"]["stall_after_s"] < stalled_after_s < st["input"]["stall_after_s"] + 1.0, st["input"]
            cam_st = _status(bus, keys.status(name, cam.rooftop, "camera", cam.id))
            assert cam_st["input"]["inputs"] == 0  # no simulator: no frame ever arrived
        res = subprocess.run(uavfuse_cmd("doctor", "--site", str(SITE), "--connect", router, "--listen", "0.2"),
                             check=False, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
        out = res.stdout
        assert res.returncode == exitcodes.CHECK_FAILED
        assert f"[FAIL] radar {radar.id} on {radar.rooftop}: no input for" in out, out
        assert f"[FAIL] camera {cam.id} on {cam.rooftop}: no input for" in out, out
        print(f"radar stalled in status {stalled_after_s:.2f} s after its last dwell")
    finally:
        outs = [(stop_process(p), p.stdout.read()) for p in procs]
    assert all(code == 0 for code, _ in outs), outs
    assert all("source stalled" in out for _, out in outs), [o[-1500:] for _, o in outs]


def test_a_stream_password_from_a_source_file_never_shows(router, tmp_path):
    site = load_site(SITE)
    secret = tmp_path / "cam.source"
    secret.write_text("rtsp://admin:hunter2@127.0.0.1:1/main\n")
    res = subprocess.run(uavfuse_cmd("camera", "--site", str(SITE), "--camera", site.cameras[0].id,
                                     "--connect", router, "--source", f"file:{secret}"),
                         check=False, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert res.returncode == exitcodes.INPUT_UNAVAILABLE, res.stderr[-2000:]
    assert "hunter2" not in res.stderr + res.stdout and "admin:***@127.0.0.1:1" in res.stderr, res.stderr[-2000:]
