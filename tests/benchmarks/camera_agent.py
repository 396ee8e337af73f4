"""Camera agent pipeline benchmark: decode -> preprocess -> infer -> NMS -> track -> publish.

Two measurements on the demo site's ``west-cam1`` (1280 x 720), frames rendered by the
camera simulator (day, three targets) and JPEG-encoded once, then cycled:

A. In process, per stage: wire decode + JPEG decode; the detector (letterbox + blob,
   onnxruntime, output decode + NMS; split out on a subset); appearance + DeepSORT + message;
   msgpack encode. Medians over the frames; the pipeline rate is 1 / (sum of the medians).
B. Real processes: a Zenoh router, ``uavfuse camera`` (the CLI, Zenoh source) and this
   script as the frame publisher, over loopback TCP. Closed loop (the next frame is sent
   when the previous frame's detections arrive) gives the sustained pipeline rate including
   transport; open loop at 30 fps gives the delivered rate, the skipped-frame count and the
   capture-to-detections latency.

Model: ``$UAVFUSE_CAMERA_MODEL`` or the shipped model (``deploy/models``, int8 first).
Writes ``results/camera_agent.json`` and ``results/camera_agent.md``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common import keys
from common.bus import Bus
from common.codec import decode, encode
from common.config import load_site
from common.messages import CameraDetections, CameraFrame
from common.sensors import build_cameras
from services.camera.agent import CameraAgent, default_model_path
from services.camera.frame_source import Frame
from tests.conftest import free_port, start_router, stop_process, uavfuse_cmd

RESULTS = ROOT / "tests" / "benchmarks" / "results"
SITE = ROOT / "deploy" / "sites" / "demo.toml"
CAMERA = "west-cam1"


def render_jpegs(n: int = 40) -> list[bytes]:
    """``n`` frames at 10 fps of three targets swaying sinusoidally (2 m, period n frames), so the
    cycle wraps smoothly and accelerations stay physical (under 5 m/s^2 at n = 40)."""
    from simulators.camera_render import render_frame
    from simulators.environment import Environment
    from simulators.targets import TargetState, draw_params

    cam = build_cameras(load_site(SITE))[CAMERA]
    rng = np.random.default_rng(5)
    specs = [("quadrotor", [-4.0, -1.5, 40.0]), ("helicopter", [5.0, -3.0, 70.0]), ("bird", [1.0, -0.5, 25.0])]
    params = [draw_params(c, rng) for c, _ in specs]
    out = []
    w = 2 * np.pi / (n * 0.1)
    for k in range(n):
        t = 0.1 * k
        dx, vx = 2.0 * np.sin(w * t), 2.0 * w * np.cos(w * t)
        states = []
        for i, ((_, p_cam), par) in enumerate(zip(specs, params)):
            p = cam.position_enu_m + cam.R_enu_from_cam @ (np.array(p_cam) + np.array([dx, 0.0, 0.0]))
            states.append(TargetState(i + 1, par, t, p, cam.R_enu_from_cam @ np.array([vx, 0.0, 0.0])))
        img, _ = render_frame(cam, states, Environment.preset("day"), t, rng)
        _, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        out.append(buf.tobytes())
    return out


class _Cached:
    """Hands the agent the detections already computed (and timed) for this frame."""

    def __init__(self, det):
        self.classes = det.classes
        self.result = None

    def detect(self, bgr):
        return self.result


def in_process(model: Path, jpegs: list[bytes], n_frames: int = 200) -> dict:
    from services.camera.detector import OnnxDetector

    site = load_site(SITE)
    det = OnnxDetector(str(model), threads=2)
    cached = _Cached(det)
    agent = CameraAgent(site, CAMERA, cached)
    payloads = [encode(CameraFrame(camera_id=CAMERA, stamp_ns=1, seq=0, jpeg=j)) for j in jpegs]
    stages = {k: [] for k in ("decode", "detect", "track_and_message", "encode")}
    t0_ns = time.time_ns()
    n_dets = []
    for k in range(n_frames + 10):
        p = payloads[k % len(payloads)]
        t = time.perf_counter()
        msg_in = decode(p, CameraFrame, max_bytes=17 * 2**20)
        bgr = cv2.imdecode(np.frombuffer(msg_in.jpeg, np.uint8), cv2.IMREAD_COLOR)
        t1 = time.perf_counter()
        cached.result = det.detect(bgr)  # letterbox + blob, onnxruntime, decode + NMS
        t2 = time.perf_counter()
        msg = agent.process(Frame(bgr, t0_ns + int(k * 1e8), k))  # appearance + DeepSORT + message
        t3 = time.perf_counter()
        encode(msg)
        t4 = time.perf_counter()
        if k >= 10:  # warm-up
            for name, v in zip(stages, (t1 - t, t2 - t1, t3 - t2, t4 - t3)):
                stages[name].append(v)
            n_dets.append(len(msg.detections))
    # the detector's own split, on a subset of the same frames
    split = {"preprocess": [], "infer": [], "postprocess_nms": []}
    for k in range(60):
        bgr = cv2.imdecode(np.frombuffer(jpegs[k % len(jpegs)], np.uint8), cv2.IMREAD_COLOR)
        t = time.perf_counter()
        blob, _, _ = det.preprocess(bgr)
        t1 = time.perf_counter()
        outs = det.infer(blob)
        t2 = time.perf_counter()
        det.decode(outs, det.score_threshold)
        t3 = time.perf_counter()
        if k >= 10:
            split["preprocess"].append(t1 - t)
            split["infer"].append(t2 - t1)
            split["postprocess_nms"].append(t3 - t2)
    med = {k: 1e3 * float(np.median(v)) for k, v in stages.items()}
    total = sum(med.values())
    return {"stages_ms_median": med, "detect_split_ms_median": {k: 1e3 * float(np.median(v)) for k, v in split.items()},
            "total_ms": total, "fps": 1e3 / total, "frames": n_frames,
            "detections_per_frame_mean": float(np.mean(n_dets)), "model": model.name,
            "input_size_hw": list(det.size_hw), "ort_threads": 2}


def with_processes(model: Path, jpegs: list[bytes], closed_s: float = 10.0, open_s: float = 10.0,
                   open_fps: float = 30.0) -> dict:
    site = load_site(SITE)
    cam = site.camera(CAMERA)
    name, roof = site.site.name, cam.rooftop
    port = free_port()
    router = start_router(port)
    ep = f"tcp/127.0.0.1:{port}"
    agent = None
    try:
        with Bus(site.bus.model_copy(update={"connect": [ep]})) as bus:
            presence = bus.watch_presence(keys.presence(name, roof, "camera", CAMERA))
            dets = bus.subscribe(keys.detections(name, roof, "camera", CAMERA))
            agent = subprocess.Popen(uavfuse_cmd("camera", "--site", str(SITE), "--camera", CAMERA, "--connect", ep,
                                                 "--model", str(model), "--log-level", "warning"),
                                     cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
            ev = presence.get(60.0)
            if ev is None or not ev.alive:
                raise RuntimeError("camera agent did not come up")
            k_frames = keys.frames(name, roof, "camera", CAMERA)
            seq = 0

            def send():
                nonlocal seq
                bus.put(k_frames, encode(CameraFrame(camera_id=CAMERA, stamp_ns=time.time_ns(), seq=seq,
                                                     jpeg=jpegs[seq % len(jpegs)])))
                seq += 1

            # warm-up
            for _ in range(10):
                send()
                dets.get(5.0)
            # closed loop
            t_end = time.monotonic() + closed_s
            n, lat = 0, []
            t_start = time.monotonic()
            while time.monotonic() < t_end:
                send()
                r = dets.get(5.0)
                if r is None:
                    break
                m = decode(r.payload, CameraDetections)
                lat.append((r.arrival_ns - m.stamp_ns) / 1e6)
                n += 1
            closed = {"fps": n / (time.monotonic() - t_start), "latency_ms_median": float(np.median(lat)),
                      "latency_ms_p90": float(np.percentile(lat, 90)), "frames": n}
            dets.drain()
            # open loop at open_fps
            period = 1.0 / open_fps
            sent = 0
            got, lat = [], []
            t_next = time.monotonic()
            t_start = t_next
            while time.monotonic() - t_start < open_s:
                send()
                sent += 1
                t_next += period
                while True:
                    r = dets.get(max(t_next - time.monotonic(), 0.0))
                    if r is not None:
                        got.append(r)
                    if time.monotonic() >= t_next:
                        break
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                r = dets.get(0.2)
                if r is not None:
                    got.append(r)
            for r in got:
                lat.append((r.arrival_ns - decode(r.payload, CameraDetections).stamp_ns) / 1e6)
            status = json.loads(bus.query(keys.status(name, roof, "camera", CAMERA))[0].payload)
            open_loop = {"sent_fps": open_fps, "sent": sent, "delivered": len(got),
                         "delivered_fps": len(got) / open_s, "skipped_by_agent": status["source"].get("skipped", 0),
                         "latency_ms_median": float(np.median(lat)) if lat else None,
                         "latency_ms_p90": float(np.percentile(lat, 90)) if lat else None}
            agent.send_signal(signal.SIGTERM)
            t0 = time.monotonic()
            rc = agent.wait(10.0)
            stop_s = time.monotonic() - t0
        return {"closed_loop": closed, "open_loop": open_loop, "sigterm_exit_s": stop_s, "exit_code": rc}
    finally:
        if agent is not None and agent.poll() is None:
            agent.kill()
        stop_process(router)


def main() -> int:
    model = default_model_path()
    if model is None or not model.is_file():
        print("no detector model (deploy/models/*.onnx or $UAVFUSE_CAMERA_MODEL)", file=sys.stderr)
        return 1
    jpegs = render_jpegs()
    load = os.getloadavg()
    a = in_process(model, jpegs)
    print("in process", json.dumps(a), flush=True)
    b = with_processes(model, jpegs)
    print("processes", json.dumps(b), flush=True)
    res = {"in_process": a, "processes": b, "loadavg_1m_at_start": load[0],
           "jpeg_kb_mean": float(np.mean([len(j) for j in jpegs]) / 1024)}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "camera_agent.json").write_text(json.dumps(res, indent=2))
    st = a["stages_ms_median"]
    c, o = b["closed_loop"], b["open_loop"]
    md = ["## camera_agent", "",
          (f"Whole camera pipeline, single camera `{CAMERA}` (1280x720, 40 simulator frames of three targets swaying, cycled; JPEG "
           f"~{res['jpeg_kb_mean']:.0f} kB), model `{a['model']}` at input {a['input_size_hw'][0]}x"
           f"{a['input_size_hw'][1]}, onnxruntime 2 threads. Load average at start {load[0]:.1f} (shared "
           "machine: other engineers' jobs run alongside, so these are upper bounds on time)."), "",
          "| stage (in process) | median ms |", "|---|---|"]
    for k, v in st.items():
        md.append(f"| {k} | {v:.2f} |")
        if k == "detect":
            for k2, v2 in a["detect_split_ms_median"].items():
                md.append(f"| &nbsp;&nbsp;of which {k2} | {v2:.2f} |")
    md += [f"| **total** | **{a['total_ms']:.2f}** ({a['fps']:.1f} frames/s) |", "",
           "| real processes (router + `uavfuse camera` + publisher, TCP loopback) | value |", "|---|---|",
           f"| closed loop: sustained rate | {c['fps']:.1f} frames/s |",
           (f"| closed loop: capture -> detections latency median / p90 | {c['latency_ms_median']:.1f} / "
            f"{c['latency_ms_p90']:.1f} ms |"),
           (f"| open loop at {o['sent_fps']:.0f} fps: delivered | {o['delivered']} of {o['sent']} "
            f"({o['delivered_fps']:.1f} frames/s), agent skipped {o['skipped_by_agent']} |"),
           f"| open loop latency median / p90 | {o['latency_ms_median']:.1f} / {o['latency_ms_p90']:.1f} ms |",
           f"| SIGTERM to exit | {b['sigterm_exit_s']:.2f} s (exit code {b['exit_code']}) |", ""]
    (RESULTS / "camera_agent.md").write_text("\n".join(md))
    print("wrote", RESULTS / "camera_agent.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
