"""Detector benchmark: onnxruntime time fp32 vs int8, held-out AP, GFLOP/s vs peak, and a peer.

For the shipped model (``deploy/models/uavfuse-yolov3-tiny.onnx`` and its ``-int8``):
median onnxruntime inference (2 intra-op threads) at the shipped input on letterboxed
held-out frames, the whole ``detect()`` (letterbox + infer + decode + NMS), held-out AP50
(the card's metrics, measured by ``uavfuse detector evaluate``), achieved GFLOP/s
(FLOPs counted by torch's FlopCounterMode on the same graph) against the CPU's fp32 peak.
Peer in the same run: a full-width YOLOv3-tiny (darknet cfg: 16..1024 channels, two
heads) at 416x416, random weights (timing only), exported and run the same way.

Writes ``results/detector.json`` and ``results/detector.md``.
Run: ``.venv/bin/python benchmarks/detector.py`` (needs the ``train`` extra for the FLOP count).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.camera.detector import OnnxDetector  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
MODEL = ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny.onnx"
N = 100


def frames(n=20):
    d = ROOT / "runs" / "detector" / "data" / "eval_seed1001_n600" / "frames"
    files = sorted(d.glob("*.jpg"))[:n]
    if files:
        return [cv2.imread(str(f)) for f in files]
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8) for _ in range(n)]


def time_detector(det: OnnxDetector, imgs) -> dict:
    blobs = [det.preprocess(im)[0] for im in imgs]
    for b in blobs[:5]:
        det.infer(b)
    ti, td = [], []
    for k in range(N):
        b = blobs[k % len(blobs)]
        t0 = time.perf_counter()
        det.infer(b)
        ti.append(time.perf_counter() - t0)
    for k in range(N // 2):
        t0 = time.perf_counter()
        det.detect(imgs[k % len(imgs)])
        td.append(time.perf_counter() - t0)
    return {"infer_ms_median": round(1e3 * float(np.median(ti)), 2), "infer_ms_p90": round(1e3 * float(np.percentile(ti, 90)), 2),
            "detect_ms_median": round(1e3 * float(np.median(td)), 2)}


def cpu_peak_gflops(threads: int = 2) -> tuple[float, str]:
    """fp32 peak: threads x GHz x 32 FLOP/cycle (Zen4: two 256-bit FMA pipes; AVX-512 is double-pumped)."""
    mhz = 0.0
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("cpu MHz"):
            mhz = max(mhz, float(line.split(":")[1]))
    ghz = mhz / 1e3 if mhz else 3.0
    return threads * ghz * 32, f"{threads} cores x {ghz:.2f} GHz x 32 fp32 FLOP/cycle"


def count_gflop(card: dict) -> float | None:
    try:
        import torch
        from torch.utils.flop_counter import FlopCounterMode

        from services.detector.model import build_model
    except ImportError:
        return None
    H, W = card["input"]["size_hw"]
    m = build_model(len(card["classes"]), card["backbone"], tuple(card["widths"]) or None).eval()
    with FlopCounterMode(display=False) as fc, torch.no_grad():
        m(torch.zeros(1, 3, H, W))
    return fc.get_total_flops() / 1e9


def peer_tiny_416(tmp: Path) -> tuple[Path, float]:
    """Full-width YOLOv3-tiny (darknet yolov3-tiny.cfg layout) at 416, random weights."""
    import torch
    from torch import nn
    from torch.utils.flop_counter import FlopCounterMode

    def cb(i, o, k=3):
        return nn.Sequential(nn.Conv2d(i, o, k, 1, k // 2, bias=False), nn.BatchNorm2d(o), nn.LeakyReLU(0.1))

    class Tiny(nn.Module):
        def __init__(self, no=24):
            super().__init__()
            self.a = nn.Sequential(cb(3, 16), nn.MaxPool2d(2), cb(16, 32), nn.MaxPool2d(2), cb(32, 64), nn.MaxPool2d(2),
                                   cb(64, 128), nn.MaxPool2d(2), cb(128, 256))
            self.b = nn.Sequential(nn.MaxPool2d(2), cb(256, 512), nn.ZeroPad2d((0, 1, 0, 1)), nn.MaxPool2d(2, 1),
                                   cb(512, 1024), cb(1024, 256, 1))
            self.h1 = nn.Sequential(cb(256, 512), nn.Conv2d(512, no, 1))
            self.r = nn.Sequential(cb(256, 128, 1), nn.Upsample(scale_factor=2))
            self.h2 = nn.Sequential(cb(384, 256), nn.Conv2d(256, no, 1))

        def forward(self, x):
            f = self.a(x)
            g = self.b(f)
            return self.h1(g), self.h2(torch.cat([self.r(g), f], 1))

    m = Tiny().eval()
    x = torch.zeros(1, 3, 416, 416)
    with FlopCounterMode(display=False) as fc, torch.no_grad():
        m(x)
    p = tmp / "peer.onnx"
    torch.onnx.export(m, x, str(p), opset_version=17, input_names=["images"], dynamo=False)
    card = {"classes": ["helicopter", "quadrotor", "bird"], "input": {"name": "images", "size_hw": [416, 416]},
            "outputs": {"layout": "raw_heads", "anchors_px": [[10, 14], [23, 27], [37, 58], [81, 82], [135, 169],
                                                               [344, 319]]}}
    p.with_suffix(".json").write_text(json.dumps(card))
    return p, fc.get_total_flops() / 1e9


def main() -> int:
    import onnxruntime

    imgs = frames()
    card = json.loads(MODEL.with_suffix(".json").read_text())
    gflop = count_gflop(card)
    peak, peak_note = cpu_peak_gflops(2)
    rows = {}
    for name, path in (("fp32", MODEL), ("int8", MODEL.with_name(MODEL.stem + "-int8.onnx"))):
        if not path.exists():
            continue
        det = OnnxDetector(path, threads=2)
        t = time_detector(det, imgs)
        met = card.get("metrics", {}).get(name, {})
        s = met.get("summary", {})
        rows[name] = {**t, "ap50_day_ge16px": s.get("ap50_day_ge16px"), "ap50_all": s.get("ap50_all"),
                      "ap50_95_all": s.get("ap50_95_all"), "ap50_night": s.get("ap50_night"),
                      "size_mb": round(path.stat().st_size / 1e6, 2)}
        if gflop:
            rows[name]["gflop_per_s"] = round(gflop / (t["infer_ms_median"] / 1e3), 1)
    with tempfile.TemporaryDirectory() as tmp:
        peer_path, peer_gflop = peer_tiny_416(Path(tmp))
        pdet = OnnxDetector(peer_path, threads=2)
        blob = np.random.default_rng(0).random((1, 3, 416, 416), dtype=np.float32)
        for _ in range(5):
            pdet.infer(blob)
        ts = []
        for _ in range(N // 2):
            t0 = time.perf_counter()
            pdet.infer(blob)
            ts.append(time.perf_counter() - t0)
        peer = {"infer_ms_median": round(1e3 * float(np.median(ts)), 2), "gflop": round(peer_gflop, 2),
                "gflop_per_s": round(peer_gflop / float(np.median(ts)), 1)}
    out = {"model": MODEL.name, "input_hw": card["input"]["size_hw"], "gflop": round(gflop, 3) if gflop else None,
           "cpu_fp32_peak_gflop_per_s": round(peak, 1), "peak_note": peak_note, "onnxruntime": onnxruntime.__version__,
           "results": rows, "peer_yolov3_tiny_416_fp32": peer}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "detector.json").write_text(json.dumps(out, indent=1))
    H, W = card["input"]["size_hw"]
    lines = ["## detector\n",
             f"Shipped YOLOv3 ({card['backbone']}, widths {card['widths']}, heads at strides 8/16/32) at "
             f"{W}x{H} input ({out['gflop']} GFLOP per frame), onnxruntime {onnxruntime.__version__}, 2 intra-op "
             f"threads, {N} runs on letterboxed held-out frames. AP from the model card (held-out set, seed "
             f"{card['training']['heldout_seed']}, {card['training']['heldout_frames']} frames). CPU fp32 peak "
             f"{out['cpu_fp32_peak_gflop_per_s']} GFLOP/s ({peak_note}).\n",
             "| model | infer ms median | p90 | detect() ms median | GFLOP/s | % fp32 peak | AP50 day >=16 px | "
             "AP50 all | AP50-95 all | AP50 night | MB |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        pct = round(100 * r.get("gflop_per_s", 0) / peak, 1) if r.get("gflop_per_s") else "-"
        lines.append(f"| {name} | {r['infer_ms_median']} | {r['infer_ms_p90']} | {r['detect_ms_median']} | "
                     f"{r.get('gflop_per_s', '-')} | {pct} | {r['ap50_day_ge16px']} | {r['ap50_all']} | "
                     f"{r['ap50_95_all']} | {r['ap50_night']} | {r['size_mb']} |")
    lines.append(f"| peer: full-width YOLOv3-tiny 416x416 fp32 (random weights) | {peer['infer_ms_median']} | - | - | "
                 f"{peer['gflop_per_s']} | {round(100 * peer['gflop_per_s'] / peak, 1)} | - | - | - | - | - |")
    lines.append(f"\nPeer GFLOP per frame: {peer['gflop']}. int8 GFLOP/s counts the same multiply-adds as fp32 "
                 "(operations, not fp32 FLOPs).\n")
    (RESULTS / "detector.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
