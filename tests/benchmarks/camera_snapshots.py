"""Cost of the camera agent's snapshot stream (services/camera/snapshots.py) on its frame loop.

Frames: the camera simulator's 1280 x 720 frames of ``tests/benchmarks/camera_agent.py``
(three targets), through the real detector and ``CameraAgent.process``. Interleaved blocks of
frames with snapshots off and on; with them on, one frame in ``fps / rate`` (5 at the demo
camera's 5 fps and 1 Hz) offers a snapshot, so what the loop pays per frame at 1 Hz is the
offer time / 5. Reported: ``process`` ms per frame (off / on: what the worker thread costs the
loop through the GIL and the cores), the loop's offer ms (the crop copies), the worker's ms per
snapshot (resize + JPEG + message), and the snapshot size. The put goes to a counting sink (the
bus's own cost of a ~10 KB put is in BENCHMARKS "Bus throughput").

    nice -n 10 .venv/bin/python tests/benchmarks/camera_snapshots.py [--frames 300]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.config import load_site
from common.logs import RejectCounter
from services.camera.agent import CameraAgent, default_model_path, log
from services.camera.frame_source import Frame
from services.camera.snapshots import SnapshotStream
from tests.benchmarks.camera_agent import CAMERA, SITE, render_jpegs

RESULTS = ROOT / "tests" / "benchmarks" / "results"


def markdown(r: dict) -> str:
    p = r["process_ms_p50"]
    return (f"## camera_snapshots\n\nThe camera agent's snapshot stream at 1 Hz (one frame in {r['every']} at 5 fps), "
            f"`west-cam1` 1280x720 simulator frames of three targets, the real detector, {r['frames']} frames in "
            f"alternating blocks of 20 with snapshots off / on, load average {r['load'][0]:.1f} at the end.\n\n"
            "| measure | median |\n|---|---|\n"
            f"| frame loop per offered snapshot (crop copies) | {r['offer_ms_p50']} ms (max {r['offer_ms_max']}) |\n"
            f"| frame loop per frame at 1 Hz | {r['offer_ms_per_frame_p50']} ms |\n"
            f"| worker per snapshot (resize + JPEG + message) | {r['worker_ms_per_snapshot_p50']} ms |\n"
            f"| `CameraAgent.process` per frame, snapshots off / on | {p['off']} / {p['on']} ms |\n"
            f"| crops per snapshot, bytes per snapshot | {r['crops_per_snapshot_p50']}, {r['snapshot_bytes_p50']} |\n"
            f"| snapshots published / skipped (worker busy) | {r['snapshots']['published']} / "
            f"{r['snapshots']['skipped_busy']} |\n")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--every", type=int, default=5, help="frames per snapshot (camera fps / snapshot Hz)")
    args = ap.parse_args()
    from services.camera.detector import OnnxDetector

    frames = [cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR) for j in render_jpegs(40)]
    agent = CameraAgent(load_site(SITE), CAMERA, OnnxDetector(str(default_model_path()), threads=2))
    sizes: list[int] = []
    stream = SnapshotStream(lambda p: sizes.append(len(p)), 1e6, RejectCounter(log))
    proc_ms: dict[str, list[float]] = {"off": [], "on": []}
    offer_ms, encode_ms, crops = [], [], []
    t0_ns = time.time_ns()
    for k in range(args.frames + 20):
        mode = "on" if (k // 20) % 2 else "off"  # blocks of 20 frames, alternating
        bgr = frames[k % len(frames)]
        t = time.perf_counter()
        msg = agent.process(Frame(bgr, t0_ns + int(k * 2e8), k))
        dt = 1e3 * (time.perf_counter() - t)
        if k >= 20:
            proc_ms[mode].append(dt)
        if mode == "on" and k % args.every == 0:
            stream._next = 0.0  # due now: one frame in `every`
            if stream.offer(bgr, msg):
                crops.append(len(msg.detections))
    time.sleep(0.5)
    offer_ms, encode_ms = list(stream.offer_ms), list(stream.encode_ms)
    stream.close()
    med = lambda v: round(float(np.median(v)), 3) if v else None
    res = {"frames": args.frames, "every": args.every, "load": os.getloadavg(), "image_size_px": [1280, 720],
           "process_ms_p50": {m: med(v) for m, v in proc_ms.items()},
           "offer_ms_p50": med(offer_ms), "offer_ms_max": round(max(offer_ms), 3) if offer_ms else None,
           "offer_ms_per_frame_p50": None if not offer_ms else round(med(offer_ms) / args.every, 4),
           "worker_ms_per_snapshot_p50": med(encode_ms), "snapshots": stream.counters,
           "crops_per_snapshot_p50": med(crops), "snapshot_bytes_p50": med(sizes)}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "camera_snapshots.json").write_text(json.dumps(res, indent=2) + "\n")
    (RESULTS / "camera_snapshots.md").write_text(markdown(res))
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
