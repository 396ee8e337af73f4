"""Detector benchmark: onnxruntime time fp32 vs int8, held-out AP, GFLOP/s vs peak, and a peer.

For the shipped model (``deploy/models/uavfuse-yolov3-tiny.onnx`` and its ``-int8``):
median onnxruntime inference (2 intra-op threads) at the shipped input on letterboxed
held-out frames, the whole ``detect()`` (letterbox + infer + decode + NMS), held-out AP50
(measured in the run as shipped: the card's verifier, class weight and threshold), achieved GFLOP/s
(FLOPs counted by torch's FlopCounterMode on the same graph) against the CPU's fp32 peak.
Peer in the same run: a full-width YOLOv3-tiny (darknet cfg: 16..1024 channels, two
heads) at 416x416, random weights (timing only), exported and run the same way.

Writes ``results/detector.json`` and ``results/detector.md``.
Run: ``.venv/bin/python tests/benchmarks/detector.py`` (needs the ``train`` extra for the FLOP count).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from services.camera.detector import OnnxDetector

RESULTS = ROOT / "tests" / "benchmarks" / "results"
MODEL = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny.onnx"
N = int(os.environ.get("BENCH_N", "100"))


def frames(n=20):
    d = ROOT / "runs" / "detector" / "data" / "eval_seed1001_n600" / "frames"
    files = sorted(d.glob("*.jpg"))[:n]
    if files:
        return [cv2.imread(str(f)) for f in files]
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8) for _ in range(n)]


def cpu_peak_gflops(threads: int = 2) -> tuple[float, str]:
    """fp32 peak: threads x GHz x FLOP/cycle.

    FLOP/cycle per core: 64 on an Intel Xeon with AVX-512 (two 512-bit FMA ports), 32 on AMD
    Zen 4 (two 256-bit FMA pipes; AVX-512 double-pumped), 32 with AVX2 only. GHz is the
    nominal clock that /proc/cpuinfo reports (turbo would raise the peak).
    """
    text = Path("/proc/cpuinfo").read_text()
    mhz, model = 0.0, "unknown CPU"
    for line in text.splitlines():
        if line.startswith("cpu MHz"):
            mhz = max(mhz, float(line.split(":")[1]))
        elif line.startswith("model name"):
            model = line.split(":", 1)[1].strip()
    ghz = mhz / 1e3 if mhz else 3.0
    per_cycle = 64 if ("Intel" in model and " avx512f" in text) else 32
    return threads * ghz * per_cycle, f"{model}: {threads} cores x {ghz:.2f} GHz x {per_cycle} fp32 FLOP/cycle"


def count_gflop(card: dict, size_hw: tuple[int, int] | None = None) -> float | None:
    """GFLOP of one frame at ``size_hw`` (default the card's nominal input); None without torch."""
    try:
        import torch
        from torch.utils.flop_counter import FlopCounterMode

        from services.detector.model import build_model
    except ImportError:
        return None
    H, W = size_hw or card["input"]["size_hw"]
    m = build_model(len(card["classes"]), card["backbone"], tuple(card["widths"]) or None).eval()
    with FlopCounterMode(display=False) as fc, torch.no_grad():
        m(torch.zeros(1, 3, H, W))
    return fc.get_total_flops() / 1e9


def interleaved_s(models: dict, blobs: dict, n: int, warm: int) -> dict[str, list[float]]:
    """Round-robin ``infer`` times (s): every round times each model once on its next blob, so
    all share the machine's load alike; the first ``warm`` rounds are not kept."""
    times = {name: [] for name in models}
    for k in range(n + warm):
        for name, d in models.items():
            b = blobs[name][k % len(blobs[name])]
            t0 = time.perf_counter()
            d.infer(b)
            if k >= warm:
                times[name].append(time.perf_counter() - t0)
    return times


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


def metric_tables(mets: dict) -> list[str]:
    """Markdown tables of held-out metrics (``{"fp32": evaluate_onnx(...), "int8": ...}``, side by side)."""
    if not mets:
        return ["No held-out metrics.\n"]
    names = [n for n in ("fp32", "int8") if n in mets]
    out = ["### Held-out AP by target size (box height in source pixels, all light levels)\n",
           "| size | n targets | " + " | ".join(f"{n} AP50 | {n} AP50-95" for n in names) + " |",
           "|---|---|" + "---|---|" * len(names)]
    for size, v in mets[names[0]]["by_size"].items():
        out.append(f"| {size} | {v['n_gt']} | " + " | ".join(
            f"{mets[n]['by_size'][size]['ap50']} | {mets[n]['by_size'][size]['ap50_95']}" for n in names) + " |")
    out += ["", "### Held-out AP by light level (all sizes; `detectable` ignores targets with contrast-to-noise < 1)\n",
            "| light | frames | targets | detectable | " + " | ".join(
                f"{n} AP50 | {n} AP50-95 | {n} AP50 detectable | {n} AP50 <8px | {n} AP50 8-16px | {n} AP50 >=16px"
                for n in names) + " |",
            "|---|---|---|---|" + "---|" * 6 * len(names)]
    for light, v in mets[names[0]]["by_light"].items():
        cells = []
        for n in names:
            b, bs = mets[n]["by_light"][light], mets[n]["by_light_size"][light]
            cells.append(f"{b['ap50']} | {b['ap50_95']} | {b['ap50_detectable_only']} | {bs['lt8']} | {bs['8to16']} | "
                         f"{bs['ge16']}")
        out.append(f"| {light} | {v['frames']} | {v['n_gt']} | {v['n_detectable']} | " + " | ".join(cells) + " |")
    for key, title in (("confusion_day_ge16", "day, targets >= 16 px"), ("confusion_all", "all frames")):
        c = mets[names[0]][key]
        out += ["", f"### Confusion ({names[0]}, {title}; detections with score >= the card threshold, "
                    "matched at IoU 0.5 class-agnostically; `background` = detections matching no target of the table, "
                    "which in the >= 16 px table includes hits on smaller targets, and duplicates)\n",
                "| true \\ predicted | " + " | ".join(c["cols_pred"]) + " |", "|---|" + "---|" * len(c["cols_pred"])]
        for row_name, row in zip(c["rows_gt"], c["matrix"]):
            out.append(f"| {row_name} | " + " | ".join(str(x) for x in row) + " |")
    return out + [""]


def main() -> int:
    import onnxruntime

    imgs = frames()
    card = json.loads(MODEL.with_suffix(".json").read_text())
    peak, peak_note = cpu_peak_gflops(2)
    models = {name: OnnxDetector(path, threads=2) for name, path in
              (("fp32", MODEL), ("int8", MODEL.with_name(MODEL.stem + "-int8.onnx"))) if path.exists()}
    with tempfile.TemporaryDirectory() as tmp:
        peer_path, peer_gflop = peer_tiny_416(Path(tmp))
        models["peer"] = OnnxDetector(peer_path, threads=2)
        blobs = {name: [d.preprocess(im)[0] for im in imgs] for name, d in models.items()}
        run_hw = tuple(int(v) for v in blobs["fp32" if "fp32" in blobs else "int8"][0].shape[2:])
        gflop = count_gflop(card, run_hw)  # at the input these frames run at (1280x720 -> 640x384 at scale 0.5)
        times = interleaved_s(models, blobs, N, warm=5)
        # large frames (the paper site's 1920x1080): a free-size model runs them at the training scale
        big = [cv2.resize(im, (1920, 1080), interpolation=cv2.INTER_LINEAR) for im in imgs[:5]]
        big_blobs = {name: [models[name].preprocess(im)[0] for im in big] for name in ("fp32", "int8") if name in models}
        big_times = interleaved_s({n: models[n] for n in big_blobs}, big_blobs, N // 2, warm=3)
        detect_ms = {}
        for name in ("fp32", "int8"):
            if name in models:
                ts = []
                for k in range(N // 2):
                    t0 = time.perf_counter()
                    models[name].detect(imgs[k % len(imgs)])
                    ts.append(time.perf_counter() - t0)
                detect_ms[name] = round(1e3 * float(np.median(ts)), 2)

    def stats(ts):
        ts = 1e3 * np.asarray(ts)
        return {"infer_ms_median": round(float(np.median(ts)), 2), "infer_ms_p90": round(float(np.percentile(ts, 90)), 2),
                "infer_ms_min": round(float(ts.min()), 2)}

    # held-out AP measured here, as shipped (the card's verifier, class weight and threshold), after the timing
    from services.detector.evaluate import evaluate_onnx, heldout_dir

    tr_card = card.get("training", {})
    held_dir = heldout_dir(ROOT / "runs" / "detector", int(tr_card.get("heldout_frames", 600)),
                           int(tr_card.get("heldout_seed", 1001)))
    held_mets = {name: evaluate_onnx(models[name].model_path, held_dir, threads=2)
                 for name in ("fp32", "int8") if name in models}
    heldout = {name: m["summary"] for name, m in held_mets.items()}
    rows = {}
    for name in ("fp32", "int8"):
        if name not in models:
            continue
        path = models[name].model_path
        t = stats(times[name])
        s = heldout[name]
        rows[name] = {**t, "detect_ms_median": detect_ms[name], "ap50_day_ge16px": s.get("ap50_day_ge16px"),
                      "ap50_all": s.get("ap50_all"), "ap50_95_all": s.get("ap50_95_all"),
                      "ap50_night": s.get("ap50_night"), "size_mb": round(path.stat().st_size / 1e6, 2)}
        rows[name]["large_frame"] = {"frame_hw": [1080, 1920], "input_hw": list(big_blobs[name][0].shape[2:]),
                                     "infer_ms_median": round(1e3 * float(np.median(big_times[name])), 2)}
        if gflop:
            rows[name]["gflop_per_s"] = round(gflop / (t["infer_ms_median"] / 1e3), 1)
            rows[name]["gflop_per_s_at_min"] = round(gflop / (t["infer_ms_min"] / 1e3), 1)
    pt = stats(times["peer"])
    peer = {**pt, "gflop": round(peer_gflop, 2), "gflop_per_s": round(peer_gflop / (pt["infer_ms_median"] / 1e3), 1)}
    load = Path("/proc/loadavg").read_text().split()[:3]
    out = {"model": MODEL.name, "input_hw": list(run_hw), "nominal_input_hw": card["input"]["size_hw"], "gflop": round(gflop, 3) if gflop else None,
           "load_average_after": load,
           "cpu_fp32_peak_gflop_per_s": round(peak, 1), "peak_note": peak_note, "onnxruntime": onnxruntime.__version__,
           "results": rows, "peer_yolov3_tiny_416_fp32": peer}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "detector.json").write_text(json.dumps(out, indent=1))
    H, W = run_hw
    lines = ["## detector\n",
             f"Shipped YOLOv3 ({card['backbone']}, widths {card['widths']}, heads at strides 8/16/32) at "
             f"{W}x{H} input (the held-out 1280x720 frames at scale 0.5; {out['gflop']} GFLOP per frame), onnxruntime {onnxruntime.__version__}, 2 intra-op "
             f"threads, {N} runs on letterboxed held-out frames. AP measured in this run as shipped (held-out set, seed "
             f"{card['training']['heldout_seed']}, {card['training']['heldout_frames']} frames). CPU fp32 peak "
             f"{out['cpu_fp32_peak_gflop_per_s']} GFLOP/s ({peak_note}).\n",
             f"Timings interleaved round-robin (each round times every model once). Load average after the run: "
             f"{' '.join(load)} on 2 cores (other engineers' jobs), so medians are inflated; `min` is the least "
             "contended run.\n",
             "| model | infer ms median | p90 | min | detect() ms median | GFLOP/s (median) | % fp32 peak | "
             "AP50 day >=16 px | AP50 all | AP50-95 all | AP50 night | MB |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        pct = round(100 * r.get("gflop_per_s", 0) / peak, 1) if r.get("gflop_per_s") else "-"
        lines.append(f"| {name} | {r['infer_ms_median']} | {r['infer_ms_p90']} | {r['infer_ms_min']} | "
                     f"{r['detect_ms_median']} | "
                     f"{r.get('gflop_per_s', '-')} | {pct} | {r['ap50_day_ge16px']} | {r['ap50_all']} | "
                     f"{r['ap50_95_all']} | {r['ap50_night']} | {r['size_mb']} |")
    lines.append(f"| peer: full-width YOLOv3-tiny 416x416 fp32 (random weights) | {peer['infer_ms_median']} | "
                 f"{peer['infer_ms_p90']} | {peer['infer_ms_min']} | - | "
                 f"{peer['gflop_per_s']} | {round(100 * peer['gflop_per_s'] / peak, 1)} | - | - | - | - | - |")
    lines.append(f"\nPeer GFLOP per frame: {peer['gflop']}. int8 GFLOP/s counts the same multiply-adds as fp32 "
                 "(operations, not fp32 FLOPs).\n")
    big_rows = [f"{n} {r['large_frame']['infer_ms_median']} ms (input {r['large_frame']['input_hw'][1]}x"
                f"{r['large_frame']['input_hw'][0]})" for n, r in rows.items()]
    scale = card["input"].get("source_scale")
    lines.append("Large frames (1920x1080, upscaled held-out frames, interleaved, same run): infer median "
                 + "; ".join(big_rows) + ". " + (f"The model has a free input size: a frame is never letterboxed "
                                                 f"below the training scale {scale} (1280x720 keeps 640x384).\n"
                                                 if scale else "Fixed input: large frames are shrunk to fit.\n"))
    tr = card.get("training", {})
    if tr:
        lines.append(f"Training: {tr.get('steps')} steps of batch {tr.get('batch')} ({tr.get('epochs')} epochs of "
                     f"{tr.get('crops_per_epoch')} {tr.get('crop_px')} px crops) in {tr.get('wall_minutes')} min wall "
                     f"on {tr.get('train_frames')} simulated frames (seed {tr.get('train_seed')}); weights: "
                     f"{tr.get('weights', 'last')}; recipe {json.dumps(tr.get('recipe', {}))}.\n")
    q = card.get("quantisation")
    if q:
        lines.append(f"int8: {q['format']}, {q['weights']} weights, {q['activations']} activations, "
                     f"{q['calibrate_method']} calibration on {q['calibration_frames']} {q['calibration_data']} frames; "
                     f"kept in float: {', '.join(q['float_nodes']) or 'nothing'}.\n")
    sweep = ROOT / "runs" / "int8" / "sweep.jsonl"
    if sweep.exists():
        recs = [json.loads(x) for x in sweep.read_text().splitlines() if x.strip()]
        lines += [("### int8 options, measured (same fp32 weights, same held-out set; infer ms from the evaluation "
                   "run, 1 thread, shared machine)\n"),
                  (f"Measured on the model trained before this one (its fp32 row below), {time.strftime('%Y-%m-%d', time.gmtime(sweep.stat().st_mtime))}; "
                   "the shipped model uses the chosen variant (first+heads in float, MinMax, 64 frames).\n"
                   if recs and recs[0].get("ap50_day_ge16px") != card.get("metrics", {}).get("fp32", {}).get("summary", {}).get("ap50_day_ge16px") else ""),
                  ("| variant | calibration | frames | kept in float | AP50 day >=16 px | AP50 all | AP50-95 all | "
                   "infer ms median | load |"), "|---|---|---|---|---|---|---|---|---|"]
        for r in recs:
            lines.append(f"| {r['name']} | {r.get('calibrate_method', 'minmax') if r['name'] != 'fp32' else '-'} | "
                         f"{r.get('n_frames', '-')} | {r.get('exclude', '-')} | {r['ap50_day_ge16px']} | "
                         f"{r['ap50_all']} | {r['ap50_95_all']} | {r['infer_ms_median']} | {round(r['load'], 2)} |")
        lines.append("")
    ev = {n: held_mets.get(n, {}).get("timing") for n in ("fp32", "int8")}
    if all(ev.values()):
        lines.append(f"Timing during the held-out evaluation (this run, {ev['fp32']['frames']} frames, "
                     "not interleaved): "
                     f"fp32 infer median {ev['fp32']['infer_ms_median']} ms, "
                     f"detect() {ev['fp32']['detect_ms_median']} ms; int8 infer {ev['int8']['infer_ms_median']} ms, "
                     f"detect() {ev['int8']['detect_ms_median']} ms.\n")
    lines += metric_tables(held_mets)
    extra = ROOT / card.get("training", {}).get("run_dir", "runs/detector") / "heldout_416.json"  # same weights
    if extra.exists():
        m416 = json.loads(extra.read_text())
        fp = card.get("metrics", {}).get("fp32", {})
        lines += [("### Input size, measured (same weights, fp32, same held-out set; infer ms from each evaluation "
                   "run, not interleaved)\n"),
                  "| input | AP50 <8 px | 8-16 px | 16-32 px | >=32 px | all | AP50 day >=16 px | infer ms median |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, m in (("640x384 (shipped)", fp), ("416x256", m416)):
            if m:
                b = m["by_size"]
                lines.append(f"| {name} | {b['lt8']['ap50']} | {b['8to16']['ap50']} | {b['16to32']['ap50']} | "
                             f"{b['ge32']['ap50']} | {b['all']['ap50']} | {m['summary']['ap50_day_ge16px']} | "
                             f"{m['timing']['infer_ms_median']} |")
        lines.append("")
    (RESULTS / "detector.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
