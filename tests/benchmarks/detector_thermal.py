"""Thermal detector benchmark: the shipped thermal models on real and rendered thermal frames, their speed.

Accuracy: ``services.detector.real_eval`` over every 5th frame of the ir split's ``val``
videos (never trained or tuned on), fp32 and int8, at the card's threshold; and
``services.detector.evaluate`` on a rendered thermal held-out set (seed 1001, 600 frames at
640x512 with scenery; the training set is seed 1). Speed: onnxruntime inference on real
320x256 and rendered 640x512 thermal frames, fp32 and int8 interleaved round-robin, 2 threads.
The simulated scenarios' figures (``sim run --report`` of city-night and city-night-thermal,
``sim paper --thermal --report``) are read from ``reports/thermal-scenarios/`` when runs left
them there (each with its own time stamp; they are not rerun here).
Writes ``results/detector_thermal.{json,md}``; skipped (with a note) without ``../shared``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a script, as make bench does

from services.camera.detector import OnnxDetector
from services.detector.evaluate import evaluate_onnx
from services.detector.real_eval import collect_videos, real_metrics
from services.detector.real_video import (
    DEFAULT_ROOT,
    iter_labelled_frames,
    load_split,
    load_video_labels,
)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
MODEL = ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny-thermal.onnx"
SPLIT = ROOT / "services" / "detector" / "splits" / "drone-videos-ir-v1.json"
HELDOUT = ROOT / "runs" / "detector-ir2" / "data" / "eval_thermal_scenery_seed1001_n600"
SCENARIOS = ROOT / "reports" / "thermal-scenarios"
N = 200


def _f(x):
    return "-" if x is None else x


def heldout_dir() -> Path:
    """The rendered thermal held-out set (built once: 600 frames, seed 1001, scenery)."""
    if not (HELDOUT / "meta.json").exists():
        from simulators.frame_dataset import build_dataset

        build_dataset(HELDOUT, 600, 1001, store="jpeg", frames_per_camera=4, scenery=True, modality="thermal")
    return HELDOUT


def rendered_summary(m: dict) -> dict:
    """AP50 by size and light; of the targets matched at IoU 0.5 (confusion_all), the share given their own class."""
    conf = m["confusion_all"]
    mat = np.asarray(conf["matrix"])
    n = mat.shape[0] - 1
    matched = mat[:n, :n]
    per_class = {c: (round(float(matched[i, i] / matched[i].sum()), 4) if matched[i].sum() else None)
                 for i, c in enumerate(conf["rows_gt"][:n])}
    return {"ap50_all": m["by_size"]["all"]["ap50"], "ap50_8to16": m["by_size"]["8to16"]["ap50"],
            "ap50_ge16": m["by_size"]["ge16"]["ap50"], "ap50_day": m["by_light"]["day"]["ap50"],
            "ap50_night": m["by_light"]["night"]["ap50"],
            "recall_at_threshold": round(float(matched.sum() / max(mat[:n].sum(), 1)), 4),
            "class_accuracy_matched": round(float(np.trace(matched) / max(matched.sum(), 1)), 4),
            "class_accuracy_by_class": per_class, "confusion_all": conf}


def _cameras(summary: dict, modality: str, thermal_ids: set) -> tuple:
    """(share correct, detection rate) over the cameras of one modality, pooled by matched / in-view counts."""
    ev = summary["evaluation"]["sensors"]
    cams = [s for n, s in ev.items() if s["kind"] == "camera" and ((n in thermal_ids) == (modality == "thermal"))]
    matched = sum(s["matched"] for s in cams)
    if not cams:
        return None, None
    correct = sum((s["fraction_correct"] or 0.0) * s["matched"] for s in cams)
    return (round(correct / matched, 3) if matched else None,
            round(matched / max(sum(s["in_view"] for s in cams), 1), 3))


def paper_2t(tables: dict) -> dict:
    """Table 2T's thermal and fused scores per cell, and the paper's claims checked on the tables."""
    from services.sim.paper import claims

    v = (tables.get("Table 2T") or {}).get("values", [])
    r2 = lambda x: None if x is None else round(float(x), 2)
    return {"thermal": [r2(x.get("thermal")) for x in v], "fused": [r2(x.get("fused")) for x in v],
            "claims": "; ".join(claims(tables))}


def scenario_figures() -> dict:
    """The last sim runs' figures under ``SCENARIOS``: fused and per-camera-kind, and Table 2T."""
    out = {}
    for run in ("city-night", "city-night-thermal"):
        f = SCENARIOS / run / "summary.json"
        if not f.exists():
            continue
        s = json.loads(f.read_text())
        thermal_ids = {n for n in s["evaluation"]["sensors"] if "tcam" in n}
        vis, _ = _cameras(s, "visible", thermal_ids)
        th, th_det = _cameras(s, "thermal", thermal_ids)
        fused = s["evaluation"]["fused"]  # the figures `sim run` prints
        out[run] = {"written": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(f.stat().st_mtime)),
                    "fused_correct": round(fused["fraction_correct"], 3),
                    "fused_detection": round(fused["detection_rate"], 3), "visible_correct": vis,
                    "thermal_correct": th, "thermal_detection": th_det}
    f = SCENARIOS / "paper" / "paper_tables.json"
    if f.exists():
        t = json.loads(f.read_text())
        out["paper"] = {"written": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(f.stat().st_mtime)),
                        **paper_2t(t)}
    return out


def speed(paths: dict, images: dict, threads: int = 2) -> dict:
    dets = {n: OnnxDetector(p, threads=threads) for n, p in paths.items()}
    out = {}
    for size, imgs in images.items():
        blobs = {n: [d.preprocess(im)[0] for im in imgs] for n, d in dets.items()}
        times = {n: [] for n in dets}
        for k in range(N + 5):
            for n, d in dets.items():
                t0 = time.perf_counter()
                d.infer(blobs[n][k % len(imgs)])
                if k >= 5:
                    times[n].append(1e3 * (time.perf_counter() - t0))
        out[size] = {n: {"infer_ms_median": round(float(np.median(t)), 2),
                         "infer_ms_p90": round(float(np.percentile(t, 90)), 2),
                         "input_hw": list(blobs[n][0].shape[2:])} for n, t in times.items()}
    return out


def main() -> int:
    out_md, out_json = HERE / "results" / "detector_thermal.md", HERE / "results" / "detector_thermal.json"
    if not (DEFAULT_ROOT / "ir").is_dir():
        print(f"no thermal videos at {DEFAULT_ROOT / 'ir'}: skipped")
        return 0
    split = load_split(SPLIT)
    paths = {"fp32": MODEL, "int8": MODEL.with_name(MODEL.stem + "-int8.onnx")}
    if "--speed-only" in sys.argv:  # keep the last run's accuracy, time again (and read the scenario reports)
        doc = json.loads(out_json.read_text())
        doc["speed"], doc["speed_load"] = _speed(split), os.getloadavg()
        doc["scenarios"] = scenario_figures()
        return _write(doc, split, out_md, out_json)
    if "--scenarios-only" in sys.argv:  # keep the last run's model figures, read the scenario reports again
        doc = json.loads(out_json.read_text())
        doc["scenarios"] = scenario_figures()
        return _write(doc, split, out_md, out_json)
    load0 = os.getloadavg()
    real, rendered = {}, {}
    held = heldout_dir()
    for name, p in paths.items():
        det = OnnxDetector(p, threads=2)
        frames, timing = collect_videos(det, DEFAULT_ROOT, split["val"], sensor="ir", every=5)
        real[name] = {**real_metrics(frames, list(det.classes), det.score_threshold), "timing": timing}
        rendered[name] = rendered_summary(evaluate_onnx(p, held, threads=2))
    sp = _speed(split)
    scen = scenario_figures()
    doc = {"stamp_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_before": load0,
           "load_after": os.getloadavg(), "val_videos": len(split["val"]), "real_val": real, "rendered": rendered,
           "speed": sp, "scenarios": scen}
    return _write(doc, split, out_md, out_json)


def _speed(split: dict) -> dict:
    """Interleaved inference times on 50 real 320x256 and 50 rendered 640x512 frames, at 1 and 2 threads."""
    paths = {"fp32": MODEL, "int8": MODEL.with_name(MODEL.stem + "-int8.onnx")}
    imgs_real = [bgr for v in split["val"][:10] for _, bgr in
                 iter_labelled_frames(load_video_labels(DEFAULT_ROOT / "ir" / f"{v}.json"), 150)]
    held = heldout_dir()
    imgs_sim = [cv2.imread(str(held / "frames" / f"{k:05d}.jpg"), cv2.IMREAD_COLOR) for k in range(50)]
    return {f"{t} thread{'s' * (t > 1)}": speed(paths, {"320x256 real": imgs_real[:50], "640x512 rendered": imgs_sim}, t)
            for t in (1, 2)}


def _write(doc: dict, split: dict, out_md: Path, out_json: Path) -> int:
    real, rendered, sp, scen = doc["real_val"], doc["rendered"], doc["speed"], doc["scenarios"]
    load0, held = doc["load_before"], HELDOUT
    out_json.write_text(json.dumps(doc, indent=1))
    card = json.loads(MODEL.with_suffix(".json").read_text())
    lines = ["## thermal detector\n",
             (f"Shipped thermal models (`{MODEL.name}` and int8; trained as the card's `training` says) on the "
              f"{len(split['val'])} validation videos of `{SPLIT.name}` (every 5th frame, {real['fp32']['frames']} "
              f"frames; never trained or tuned on) and on a rendered thermal held-out set ({held.name}: seed 1001, "
              f"the training frames seed 1), score threshold from the card ({card['thresholds']['score']}). "
              f"Run {doc['stamp_utc']}, load {load0[0]:.1f} before, {doc['load_after'][0]:.1f} after, on 2 cores.\n"),
             "| measure | fp32 | int8 |", "|---|---|---|"]

    def row(label, get, res):
        lines.append(f"| {label} | {_f(get(res['fp32']))} | {_f(get(res['int8']))} |")

    for band in ("ge16", "8to16", "all"):
        row(f"real: class-agnostic AP50, label height {band}", lambda r, b=band: r["agnostic_ap50"][b], real)
        row(f"real: class-agnostic AP50 centre-hit, {band}", lambda r, b=band: r["agnostic_ap50_centre"][b], real)
    for c in real["fp32"]["per_class_ap50_ge16"]:
        row(f"real: AP50 {c} (>= 16 px)", lambda r, c=c: r["per_class_ap50_ge16"][c], real)
    t = "at_threshold"
    row("real: recall at threshold (IoU 0.5)", lambda r: r[t]["recall_iou50"], real)
    row("real: classification accuracy of matched detections", lambda r: r[t]["class_accuracy_matched"], real)
    row("real: false boxes per frame (IoU 0.5 / centre-hit)",
        lambda r: f"{r[t]['false_boxes_per_frame_iou50']} / {r[t]['false_boxes_per_frame_centre']}", real)
    row("real: airplane frames with a UAV-class box", lambda r: r[t]["airplane_frames_called_uav"], real)
    for k in ("ap50_all", "ap50_8to16", "ap50_ge16", "ap50_day", "ap50_night", "recall_at_threshold",
              "class_accuracy_matched"):
        row(f"rendered: {k}", lambda r, k=k: r[k], rendered)
    for c in ("helicopter", "quadrotor", "bird"):
        row(f"rendered: matched {c} called {c}", lambda r, c=c: r["class_accuracy_by_class"].get(c), rendered)
    lines += ["", ("Every validation frame of the ir videos holds a labelled target, so false boxes per *empty* frame "
              "(the issue's 0.05) cannot be measured on them; the false boxes per frame above are the nearest figure.")]
    sl = doc.get("speed_load", doc["load_after"])
    lines += ["", f"Inference, {N} runs per model interleaved round-robin (load {sl[0]:.1f} at the end of the timing):", "",
              "| threads | frames | model | input | infer ms median | p90 |", "|---|---|---|---|---|---|"]
    for th, by_size in sp.items():
        for size, per in by_size.items():
            for n, s in per.items():
                lines.append(f"| {th} | {size} | {n} | {s['input_hw'][1]}x{s['input_hw'][0]} | {s['infer_ms_median']} | "
                             f"{s['infer_ms_p90']} |")
    if scen:
        lines += ["", ("Simulated scenarios (`reports/thermal-scenarios/`, from their own runs; fused = the "
                  "alerts against the truth; per camera kind: matched detections given the true class):"), "",
                  ("| run | written | fused classification correct | fused detection rate | visible cameras correct | "
                  "thermal cameras correct / detection rate |"), "|---|---|---|---|---|---|"]
        for name, r in scen.items():
            if name == "paper":
                continue
            lines.append(f"| {name} | {r['written']} | {_f(r['fused_correct'])} | {_f(r['fused_detection'])} | "
                         f"{_f(r['visible_correct'])} | {_f(r['thermal_correct'])} / {_f(r['thermal_detection'])} |")
        if "paper" in scen:
            p = scen["paper"]
            lines += ["", (f"`sim paper --thermal` ({p['written']}): Table 2T recognition accuracy by the thermal camera "
                      f"{p['thermal']}, by the proposed system {p['fused']}; claims: {p['claims']}")]
    lines += ["", ("Rendered thermal frames trained beside the real videos (`detector train --render-modality thermal`): "
              "tried, not shipped; the run's figures against these are in deploy/models/README.md.")]
    out_md.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
