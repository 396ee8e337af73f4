"""A plot-level radar through its bridge (UDP in, Zenoh out) fused with the demo's cameras.

Real processes over TCP: a router, the fusion service and ``uavfuse plots``; the test plays the
two cameras (synthetic detections through the shared sensor models) and the third-party radar
(``uavfuse-plots/1`` datagrams of a target's range/azimuth/elevation with noise).
"""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode, encode
from common.config import BusSettings, load_site
from common.messages import Alert
from common.sensors import build_radar_geometry
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from tests.conftest import (
    SITES,
    assert_stops_on_sigterm,
    free_port,
    start_service,
    stop_process,
    wait_alive,
)

pytestmark = pytest.mark.slow
SITE = "demo"
PLOT_RADAR = """
[[plot_radars]]
id = "east-plots"
rooftop = "east"
offset_m = [0.0, 0.0, 3.0]
yaw_deg = 0.0
pitch_deg = 0.0
max_range_m = 2000.0
sector_az_deg = 360.0
sector_el_deg = 90.0
update_rate_hz = 2.0
accuracy = { range_std_m = 1.5, az_std_deg = 0.4, el_std_deg = 0.6 }
"""


def test_plot_radar_detections_become_fused_tracks(router, tmp_path):
    site_path = tmp_path / "site.toml"
    site_path.write_text((SITES / "demo.toml").read_text() + PLOT_RADAR)
    site = load_site(site_path)
    radar = site.plot_radar("east-plots")
    geo = build_radar_geometry(site, radar)
    port = free_port()
    fusion = start_service("fusion", "--site", str(site_path), "--connect", router, "--history-db", str(tmp_path / "h.db"))
    bridge = start_service("plots", "--site", str(site_path), "--radar", "east-plots", "--connect", router,
                     "--listen", f"127.0.0.1:{port}")
    rng = np.random.default_rng(5)
    synth = DetectionSynth(site, rng, camera_score=0.9, radar_score=None)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            alerts = bus.subscribe(keys.fusion(SITE, "alerts"))
            wait_alive(bus, keys.fusion(SITE, "service"))
            wait_alive(bus, keys.presence(SITE, "east", "radar", "east-plots"))
            udp.sendto(b"garbage", ("127.0.0.1", port))
            target = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([2.0, 0.5, 0.0]),
                                     time.time_ns())
            t_end, next_cam, next_plot = time.time() + 3.5, time.time_ns(), time.time_ns()
            while time.time() < t_end:
                now = time.time_ns()
                if now >= next_cam:
                    for cam in ("west-cam1", "east-cam1"):
                        bus.put(keys.detections(SITE, synth.suite.rooftop_of[cam], "camera", cam),
                                encode(synth.camera(cam, next_cam, [target])))
                    next_cam += 200_000_000
                if now >= next_plot:
                    r, az, el = geo.enu_to_rae(target.p_at(next_plot))[0]
                    plot = {"range_m": r + rng.normal(0, 1.5), "az_deg": np.degrees(az) + rng.normal(0, 0.4),
                            "el_deg": np.degrees(el) + rng.normal(0, 0.6), "snr_db": 18.0}
                    udp.sendto(json.dumps({"radar_id": "east-plots", "stamp_ns": next_plot,
                                           "plots": [plot]}).encode(), ("127.0.0.1", port))
                    next_plot += 500_000_000
                time.sleep(0.01)
            time.sleep(0.8)
            got = [decode(x.payload, Alert) for x in alerts.drain()]
            with_plots = [a for a in got if "east-plots" in a.sensors and a.p_enu_m is not None]
            assert with_plots, [(a.event, a.sensors) for a in got]
            a = with_plots[-1]
            assert a.label == "quadrotor"  # the radar gave no class: the cameras' evidence decides
            assert np.linalg.norm(np.array(a.p_enu_m) - target.p_at(a.stamp_ns)) < 2.5
            st = json.loads(bus.query(keys.fusion(SITE, "status"), timeout_s=3.0)[0].payload)
            assert "east-plots" not in st["sensors_offline"]
            bst = json.loads(bus.query(keys.status(SITE, "east", "radar", "east-plots"), timeout_s=3.0)[0].payload)
            assert bst["reports"] >= 6 and bst["rejected"] == {"not_json": 1}
            assert_stops_on_sigterm(bridge)
    finally:
        udp.close()
        stop_process(bridge)
        stop_process(fusion)
