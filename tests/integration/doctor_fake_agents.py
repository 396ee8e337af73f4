"""Stand-in rooftop agents for the doctor test: liveliness tokens for the site's camera and
radar, and detections of one target computed with the SHARED sensor models -- the camera's
with its yaw off by YAW_ERROR_DEG (a camera mounted differently from what the site file says).

Each answers status queries as the real agents do (``model``, ``input``); with ``--no-model``
the camera says it runs without its model.

With ``--uniform-radar`` the radar's class scores are uniform (a radar that cannot tell classes apart).

Run: python -m tests.integration.doctor_fake_agents ENDPOINT SITE_TOML YAW_ERROR_DEG [--no-model] [--uniform-radar]
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from common import keys
from common.bus import Bus, stop_event_on_signals
from common.codec import encode
from common.config import BusSettings, load_site
from common.messages import CameraDetection, CameraDetections, RadarDetection, RadarDetections
from common.sensors import build_camera, build_radars


def main() -> int:
    endpoint, site_path, yaw_err = sys.argv[1], sys.argv[2], float(sys.argv[3])
    camera_model = None if "--no-model" in sys.argv[4:] else {"path": "/models/cam.onnx", "classes": ["a", "b"]}
    radar_scores = ({"helicopter": 1 / 3, "quadrotor": 1 / 3, "bird": 1 / 3} if "--uniform-radar" in sys.argv[4:]
                    else {"quadrotor": 0.8})
    last_input = [time.monotonic()]
    site = load_site(site_path)
    cam_cfg, rad_cfg = site.cameras[0], site.radars[0]
    real_cam = build_camera(site, cam_cfg.model_copy(update={"yaw_deg": cam_cfg.yaw_deg + yaw_err}))
    radar = build_radars(site)[rad_cfg.id]
    rng = np.random.default_rng(1)
    stop = stop_event_on_signals()
    name = site.site.name
    with Bus(BusSettings(connect=[endpoint])) as bus:
        bus.declare_presence(keys.presence(name, cam_cfg.rooftop, "camera", cam_cfg.id))
        bus.declare_presence(keys.presence(name, rad_cfg.rooftop, "radar", rad_cfg.id))

        def status(model):
            def answer(_k, _p):
                age = round(time.monotonic() - last_input[0], 3)
                return json.dumps({"model": model, "input": {"frame_age_s": age, "stalled": False}}).encode()
            return answer

        bus.serve(keys.status(name, cam_cfg.rooftop, "camera", cam_cfg.id), status(camera_model))
        bus.serve(keys.status(name, rad_cfg.rooftop, "radar", rad_cfg.id),
                  status({"path": "/models/radar.onnx", "classes": ["a", "b"]}))
        print("ready", flush=True)
        seq = 0
        while not stop.wait(0.1):
            t = time.time()
            p = np.array([1.0 * np.sin(0.7 * t), 4.0 + 0.5 * np.cos(0.5 * t), 2.2])
            stamp = time.time_ns()
            uv, _ = real_cam.project(p[None, :])
            u, v = uv[0] + rng.normal(0, 1.5, 2)
            w, h = real_cam.image_size_px
            dets = []
            if 0 <= u < w and 0 <= v < h:
                dets.append(CameraDetection(bbox_px=[max(0.0, u - 20), max(0.0, v - 15), min(w, u + 20), min(h, v + 15)],
                                            center_uv_px=[float(u), float(v)], class_scores={"quadrotor": 0.9},
                                            score=0.9))
            bus.put(keys.detections(name, cam_cfg.rooftop, "camera", cam_cfg.id),
                    encode(CameraDetections(site=name, rooftop=cam_cfg.rooftop, camera_id=cam_cfg.id, stamp_ns=stamp,
                                            seq=seq, image_size_px=[w, h], detections=dets)))
            pr = p + rng.normal(0, 0.03, 3)
            r, az, el = radar.enu_to_rae(pr)[0]
            rd = RadarDetection(range_m=float(r), az_rad=float(az), el_rad=float(el), range_std_m=0.1, az_std_rad=0.02,
                                el_std_rad=0.02, p_enu_m=[float(x) for x in pr], cov_enu_m2=[0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01],
                                radial_velocity_mps=0.0, snr_db=30.0, class_scores=radar_scores)
            bus.put(keys.detections(name, rad_cfg.rooftop, "radar", rad_cfg.id),
                    encode(RadarDetections(site=name, rooftop=rad_cfg.rooftop, radar_id=rad_cfg.id, stamp_ns=stamp,
                                           seq=seq, detections=[rd])))
            seq += 1
            last_input[0] = time.monotonic()
    return 0


if __name__ == "__main__":
    sys.exit(main())
