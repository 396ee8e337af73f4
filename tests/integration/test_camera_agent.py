"""The camera agent as a real process: router + agent + this test over TCP.

Frames rendered by the camera simulator are published as ``CameraFrame`` JPEGs on the
agent's frame key; the agent runs the shipped ONNX detector and DeepSORT and must publish
one ``CameraDetections`` per frame, keep its liveliness token while up, count garbage on
its frame key without dying, answer status queries, publish its 1 Hz snapshot crops of the
detections (boxes as in the detections of the same frame), and exit within 2 s of SIGTERM
with its token gone.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import cv2
import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode, encode
from common.config import load_site
from common.messages import CameraDetections, CameraFrame, CameraSnapshot
from common.sensors import build_cameras
from services.camera.agent import default_model_path
from tests.conftest import ROOT, SITES, free_port, start_router, stop_process, uavfuse_cmd

pytestmark = pytest.mark.slow
CAMERA = "west-cam1"


def _frames(n: int = 3) -> list[bytes]:
    from simulators.camera_render import render_frame
    from simulators.environment import Environment
    from simulators.targets import TargetState, draw_params

    site = load_site(SITES / "demo.toml")
    cam = build_cameras(site)[CAMERA]
    rng = np.random.default_rng(7)
    params = draw_params("quadrotor", rng)
    out = []
    for k in range(n):
        p = cam.position_enu_m + cam.R_enu_from_cam @ np.array([-1.0 + 0.3 * k, -1.0, 28.0])
        img, _ = render_frame(cam, [TargetState(1, params, 0.1 * k, p, np.zeros(3))], Environment.preset("day"),
                              0.1 * k, rng)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        out.append(buf.tobytes())
    return out


def _wait(pred, timeout_s: float, step_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(step_s)
    return pred()


def test_camera_agent_process(router, tmp_path):
    model = default_model_path()
    if model is None or not model.is_file():
        pytest.skip("no detector model in deploy/models (set UAVFUSE_CAMERA_MODEL to run against another)")
    site = load_site(SITES / "demo.toml")
    cam_cfg = site.camera(CAMERA)
    name, roof = site.site.name, cam_cfg.rooftop
    k_frames = keys.frames(name, roof, "camera", CAMERA)
    k_det = keys.detections(name, roof, "camera", CAMERA)
    k_presence = keys.presence(name, roof, "camera", CAMERA)
    jpegs = _frames()
    preview = tmp_path / "preview"
    log_path = tmp_path / "agent.log"
    bus_settings = site.bus.model_copy(update={"connect": [router]})
    with Bus(bus_settings) as bus, open(log_path, "w") as log:
        presence = bus.watch_presence(k_presence)
        dets = bus.subscribe(k_det)
        snaps = bus.subscribe(keys.snapshot(name, roof, CAMERA))
        agent = subprocess.Popen(
            uavfuse_cmd("camera", "--site", str(SITES / "demo.toml"), "--camera", CAMERA, "--connect", router,
                        "--model", str(model), "--preview", str(preview), "--status-every", "1"),
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        try:
            ev = presence.get(30.0)
            assert ev is not None and ev.alive and ev.key == k_presence, log_path.read_text()
            assert bus.alive(k_presence) == [k_presence]

            def send(seq: int, jpeg: bytes) -> int:
                stamp = time.time_ns()
                bus.put(k_frames, encode(CameraFrame(camera_id=CAMERA, stamp_ns=stamp, seq=seq, jpeg=jpeg)))
                return stamp

            stamps = []
            # routes take a moment to settle after the token appears (puts before that are lost
            # by design): wait for the first reply, then count
            for i in range(100):
                stamps.append(send(1000 + i, jpegs[0]))
                if dets.get(0.3) is not None:
                    break
            time.sleep(0.3)
            dets.drain()
            for i in range(20):
                stamps.append(send(2000 + i, jpegs[i % len(jpegs)]))
                time.sleep(0.1)
            got = []
            _wait(lambda: got.extend(dets.drain()) or len(got) >= 20, 10.0)
            msgs = [decode(r.payload, CameraDetections) for r in got]
            assert len(msgs) >= 18, f"{len(msgs)} detection messages for 20 frames\n" + log_path.read_text()[-3000:]
            assert {m.stamp_ns for m in msgs} <= set(stamps)  # capture stamps carried through
            assert [m.seq for m in msgs] == sorted(m.seq for m in msgs)
            assert all(m.image_size_px == [1280, 720] and m.camera_id == CAMERA for m in msgs)
            # the snapshot stream (1 Hz): crops of a published frame's detections, boxes unchanged
            by_stamp = {m.stamp_ns: m for m in msgs}
            shots = [decode(r.payload, CameraSnapshot) for r in snaps.drain()]
            shots = [s for s in shots if s.stamp_ns in by_stamp]
            assert shots and any(m.detections for m in msgs), "no snapshot of the 20 frames\n" + log_path.read_text()[-2000:]
            for s in shots:
                boxes = [d.bbox_px for d in by_stamp[s.stamp_ns].detections]
                assert s.crops and all(c.bbox_uv_px in boxes for c in s.crops)
                assert all(cv2.imdecode(np.frombuffer(c.jpeg, np.uint8), cv2.IMREAD_COLOR) is not None for c in s.crops)

            # garbage on the frame key: counted, not fatal
            bus.put(k_frames, b"\x00\x01 not msgpack")
            time.sleep(0.3)  # the agent takes only the newest waiting frame: let it read this one
            bus.put(k_frames, encode(CameraFrame(camera_id=CAMERA, stamp_ns=time.time_ns(), seq=2999,
                                                 jpeg=b"\xff\xd8 broken")))
            time.sleep(0.3)
            for i in range(5):
                stamps.append(send(3000 + i, jpegs[i % len(jpegs)]))
                time.sleep(0.1)
            later = []
            _wait(lambda: later.extend(dets.drain()) or len(later) >= 5, 10.0)
            assert len(later) >= 4 and agent.poll() is None

            replies = bus.query(keys.status(name, roof, "camera", CAMERA), timeout_s=5.0)
            assert len(replies) == 1
            status = json.loads(replies[0].payload)
            assert status["rejects"].get("malformed", 0) >= 1 and status["rejects"].get("corrupt_image", 0) >= 1
            assert status["counters"]["published"] >= 22 and status["uptime_s"] > 0
            assert status["snapshots"]["published"] >= len(shots) and status["snapshots"]["rate_hz"] == 1.0
            assert len(list(preview.glob(f"{CAMERA}_*.jpg"))) >= 22

            t0 = time.monotonic()
            agent.send_signal(signal.SIGTERM)
            rc = agent.wait(5.0)
            exit_s = time.monotonic() - t0
            assert rc == 0 and exit_s < 2.0, (rc, exit_s)
            gone = _wait(lambda: any(not e.alive for e in presence.drain()), 5.0)
            assert gone, "liveliness token still there after the agent exited"
        finally:
            if agent.poll() is None:
                agent.kill()
                agent.wait()
    text = log_path.read_text()
    assert "status fps=" in text and "rejected reason=malformed" in text


def test_camera_agent_video_file_source(router, tmp_path):
    """``--source FILE``: OpenCV capture, paced at the file's rate, wall-clock stamps, exit 0 at its end."""
    model = default_model_path()
    if model is None or not model.is_file():
        pytest.skip("no detector model in deploy/models (set UAVFUSE_CAMERA_MODEL to run against another)")
    site = load_site(SITES / "demo.toml")
    roof = site.camera(CAMERA).rooftop
    clip = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 10, (1280, 720))
    frames = [cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR) for j in _frames(2)]
    for k in range(15):
        writer.write(frames[k % 2])
    writer.release()
    with Bus(site.bus.model_copy(update={"connect": [router]})) as bus:
        dets = bus.subscribe(keys.detections(site.site.name, roof, "camera", CAMERA))
        t_start = time.time_ns()
        agent = subprocess.run(
            uavfuse_cmd("camera", "--site", str(SITES / "demo.toml"), "--camera", CAMERA, "--connect", router,
                        "--model", str(model), "--source", str(clip)),
            cwd=ROOT, capture_output=True, text=True, timeout=60, check=False, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert agent.returncode == 0, agent.stdout + agent.stderr
        time.sleep(0.3)
        msgs = [decode(r.payload, CameraDetections) for r in dets.drain()]
    assert len(msgs) >= 10, agent.stderr[-2000:]
    stamps = np.array([m.stamp_ns for m in msgs])
    assert stamps[0] > t_start and np.all(np.diff(stamps) > 0)
    # paced at the file's 10 fps, not decoded as fast as possible
    assert np.median(np.diff(stamps)) / 1e9 > 0.07
    assert "video file ended" in agent.stderr


def test_camera_agent_survives_a_router_restart(tmp_path):
    """The frame stream drops with the router; the agent keeps running and resumes when it is back."""
    model = default_model_path()
    if model is None or not model.is_file():
        pytest.skip("no detector model in deploy/models (set UAVFUSE_CAMERA_MODEL to run against another)")
    site = load_site(SITES / "demo.toml")
    roof = site.camera(CAMERA).rooftop
    name = site.site.name
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = start_router(port)
    k_frames = keys.frames(name, roof, "camera", CAMERA)
    k_presence = keys.presence(name, roof, "camera", CAMERA)
    jpeg = _frames(1)[0]
    log_path = tmp_path / "agent.log"
    with open(log_path, "w") as log:
        agent = subprocess.Popen(
            uavfuse_cmd("camera", "--site", str(SITES / "demo.toml"), "--camera", CAMERA, "--connect", ep,
                        "--model", str(model)),
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        def exchange(n: int) -> int:
            """Open a session, wait for the agent's token and a first reply, send n frames, count replies.

            Declarations take a moment to reach the router (more so right after it restarted), and
            puts before the routes exist are lost by design, so the first reply is awaited first.
            """
            with Bus(site.bus.model_copy(update={"connect": [ep]})) as bus:
                presence = bus.watch_presence(k_presence)
                ev = presence.get(30.0)
                assert ev is not None and ev.alive, log_path.read_text()[-2000:]
                dets = bus.subscribe(keys.detections(name, roof, "camera", CAMERA))
                deadline = time.monotonic() + 10.0
                while time.monotonic() < deadline:
                    bus.put(k_frames, encode(CameraFrame(camera_id=CAMERA, stamp_ns=time.time_ns(), seq=0,
                                                         jpeg=jpeg)))
                    if dets.get(0.3) is not None:
                        break
                else:
                    raise AssertionError("no detections within 10 s\n" + log_path.read_text()[-2000:])
                time.sleep(0.3)
                dets.drain()
                for i in range(n):
                    bus.put(k_frames, encode(CameraFrame(camera_id=CAMERA, stamp_ns=time.time_ns(), seq=i,
                                                         jpeg=jpeg)))
                    time.sleep(0.1)
                got = []
                _wait(lambda: got.extend(dets.drain()) or len(got) >= n, 5.0)
                return len(got)

        assert exchange(5) >= 4
        stop_process(router)
        time.sleep(1.0)
        assert agent.poll() is None
        router = start_router(port)
        assert exchange(5) >= 4, log_path.read_text()[-2000:]
        assert agent.poll() is None
    finally:
        stop_process(agent)
        stop_process(router)
