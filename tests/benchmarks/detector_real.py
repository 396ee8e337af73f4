"""Real-footage detector benchmark: the shipped models on the validation videos, and their speed.

Accuracy: ``services.detector.real_eval`` over every 5th frame of the split's ``val`` videos
(never trained or tuned on), fp32 and int8, at the card's threshold. Speed: onnxruntime
inference on real 640x512 frames (the model's input for them: 640x512 at scale 1),
interleaved round-robin with the peer (a full-width YOLOv3-tiny at 416x416) in the same run.
Writes ``results/detector_real.{json,md}``; skipped (with a note) without ``../shared``.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a script, as make bench does

from services.camera.detector import OnnxDetector
from services.detector.real_eval import collect_videos, real_metrics
from services.detector.real_video import (
    DEFAULT_ROOT,
    iter_labelled_frames,
    load_split,
    load_video_labels,
)
from tests.benchmarks.detector import count_gflop, cpu_peak_gflops, interleaved_s, peer_tiny_416

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
MODEL = ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny.onnx"
N = 200


def _f(x):
    return "-" if x is None else x


def main() -> int:
    out_md, out_json = HERE / "results" / "detector_real.md", HERE / "results" / "detector_real.json"
    if not (DEFAULT_ROOT / "visible").is_dir():
        print(f"no real videos at {DEFAULT_ROOT}: skipped")
        return 0
    split = load_split()
    paths = {"fp32": MODEL, "int8": MODEL.with_name(MODEL.stem + "-int8.onnx")}
    if "--speed-only" in sys.argv:  # keep the last run's accuracy and tracking, time again
        prev = json.loads(out_json.read_text())
        return _report(split, paths, prev["accuracy"], prev["tracking_int8"], out_md, out_json)
    results = {}
    for name, p in paths.items():
        det = OnnxDetector(p, threads=2)
        t0 = time.monotonic()
        frames, timing = collect_videos(det, DEFAULT_ROOT, split["val"], every=5)
        results[name] = {**real_metrics(frames, list(det.classes), det.score_threshold), "timing": timing,
                         "wall_s": round(time.monotonic() - t0, 1)}
    # the agent's pipeline (detector + DeepSORT) over every frame of each validation video
    from services.camera.evaluate import evaluate_video
    from services.camera.evaluate import load_video_labels as load_track_labels

    tracking = []
    det = OnnxDetector(paths["int8"], threads=2)
    for v in split["val"]:
        jp = DEFAULT_ROOT / "visible" / f"{v}.json"
        tracking.append(evaluate_video(jp.with_suffix(".mp4"), load_track_labels(jp), det))
    idtp, idfp, idfn = (sum(t[k] for t in tracking) for k in ("idtp", "idfp", "idfn"))
    minutes = sum(t["frames"] / t["fps"] for t in tracking) / 60
    track_summary = {"videos": len(tracking), "idf1_overall": round(2 * idtp / max(2 * idtp + idfp + idfn, 1), 4),
                     "idf1_median_video": round(float(np.median([t["idf1"] or 0 for t in tracking])), 4),
                     "idf1_centre_hit_median_video": round(float(np.median([t["idf1_centre_hit"] or 0
                                                                              for t in tracking])), 4),
                     "id_switches_per_min": round(sum(t["id_switches"] for t in tracking) / minutes, 3),
                     "mota_median_video": round(float(np.median([t["mota"] or 0 for t in tracking])), 4),
                     "per_video": tracking}
    return _report(split, paths, results, track_summary, out_md, out_json)


def _interleaved(models: dict, imgs: list) -> dict:
    """Round-robin ``infer`` timings (ms) of each detector on the same frames."""
    blobs = {n: [d.preprocess(im)[0] for im in imgs] for n, d in models.items()}
    times = {n: 1e3 * np.asarray(t) for n, t in interleaved_s(models, blobs, N, warm=5).items()}
    return {n: {"infer_ms_median": round(float(np.median(t)), 2), "infer_ms_p90": round(float(np.percentile(t, 90)), 2),
                "infer_ms_min": round(float(np.min(t)), 2), "input_hw": list(blobs[n][0].shape[2:])}
            for n, t in times.items()}


def _report(split, paths, results, track_summary, out_md, out_json) -> int:
    # speed on real frames, interleaved with the peer
    imgs = [bgr for v in split["val"][:10] for _, bgr in
            iter_labelled_frames(load_video_labels(DEFAULT_ROOT / "visible" / f"{v}.json"), 150)]
    load0 = os.getloadavg()
    speed = {}
    with tempfile.TemporaryDirectory() as tmp:
        peer_path, peer_gflop = peer_tiny_416(Path(tmp))
        for spin in (False, True):  # the agent's sessions (no spin-wait), then onnxruntime's default
            models = {"fp32": OnnxDetector(paths["fp32"], threads=2, spin=spin),
                      "int8": OnnxDetector(paths["int8"], threads=2, spin=spin),
                      "peer": OnnxDetector(peer_path, threads=2, spin=spin)}
            sfx = "_spin" if spin else ""
            speed.update({n + sfx: s for n, s in _interleaved(models, imgs).items()})
    verifier = _verifier_cost(paths["int8"], imgs)
    gflop = count_gflop(json.loads(MODEL.with_suffix(".json").read_text()))
    peak, peak_note = cpu_peak_gflops(2)
    for n, s in speed.items():
        g = peer_gflop if n.startswith("peer") else gflop
        if g:
            s["gflop_per_s"] = round(g / (s["infer_ms_median"] / 1e3), 1)
            s["pct_fp32_peak"] = round(100 * s["gflop_per_s"] / peak, 1)
    doc = {"stamp_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_before": load0,
           "load_after": os.getloadavg(), "cpu_peak": peak_note, "gflop": gflop, "peer_gflop": peer_gflop,
           "val_videos": len(split["val"]), "accuracy": results, "speed": speed,
           "tracking_int8": track_summary, "verifier_cost": verifier}
    out_json.write_text(json.dumps(doc, indent=1))
    lines = ["## detector on real video\n",
             (f"Shipped models on the validation videos of `services/detector/splits/` ({len(split['val'])} whole "
             f"videos, every 5th frame, {results['fp32']['frames']} frames; never trained or tuned on), labels as they "
             f"are (loose on small targets), score threshold from the card. Run {doc['stamp_utc']}, load "
             f"{load0[0]:.1f} before, {doc['load_after'][0]:.1f} after, on 2 cores.\n"),
             "| measure | fp32 | int8 |", "|---|---|---|"]

    def row(label, get):
        lines.append(f"| {label} | {_f(get(results['fp32']))} | {_f(get(results['int8']))} |")

    for band in ("ge16", "8to16", "all"):
        row(f"class-agnostic AP50, label height {band}", lambda r, b=band: r["agnostic_ap50"][b])
        row(f"class-agnostic AP50 centre-hit, {band}", lambda r, b=band: r["agnostic_ap50_centre"][b])
    for c in results["fp32"]["per_class_ap50_ge16"]:
        row(f"AP50 {c} (>= 16 px)", lambda r, c=c: r["per_class_ap50_ge16"][c])
    t = "at_threshold"
    row("recall at threshold (IoU 0.5)", lambda r: r[t]["recall_iou50"])
    row("classification accuracy of matched detections", lambda r: r[t]["class_accuracy_matched"])
    row("false boxes per frame (IoU 0.5 / centre-hit)",
        lambda r: f"{r[t]['false_boxes_per_frame_iou50']} / {r[t]['false_boxes_per_frame_centre']}")
    row("airplane frames with a UAV-class box / any non-airplane box",
        lambda r: f"{r[t]['airplane_frames_called_uav']} / {r[t]['airplane_frames_called_other']}")
    lines += ["", ("By distance bin and by video class (fp32; AP50 >= 16 px, IoU / centre-hit; recall and false "
              "boxes at the threshold):"), "", "| group | frames | AP50 | AP50 centre | recall | false boxes/frame |",
              "|---|---|---|---|---|---|"]
    for key in ("by_distance", "by_video_class"):
        for g, m in results["fp32"][key].items():
            lines.append(f"| {g} | {m['frames']} | {_f(m['agnostic_ap50_ge16'])} | {_f(m['agnostic_ap50_centre_ge16'])} "
                         f"| {m['recall_iou50']} | {m['false_boxes_per_frame_iou50']} |")
    ts = track_summary
    lines += ["", (f"The camera agent's pipeline (int8 detector, class-agnostic NMS, DeepSORT; `camera evaluate`) "
              f"over every frame of the {ts['videos']} validation videos: IDF1 {ts['idf1_overall']} overall (median "
              f"per video {ts['idf1_median_video']}), identity switches {ts['id_switches_per_min']} per minute, MOTA "
              f"median per video {ts['mota_median_video']}."
              + (f" Matching a track to a label by its box centre inside the label box (the labels are loose): "
                 f"IDF1 median per video {ts['idf1_centre_hit_median_video']}."
                 if "idf1_centre_hit_median_video" in ts else ""))]
    lines += ["", (f"Inference on real 640x512 frames, {N} runs interleaved round-robin with the peer, 2 threads each; "
              "first with the camera agent's sessions (threads do not spin-wait after a run), then with "
              "onnxruntime's default spin-wait (`spin`), where each idle session's threads keep the cores busy "
              f"while the next session runs. GFLOP per frame: {gflop:.3f} (640x512), peer {peer_gflop:.2f}; % of the "
              f"fp32 peak ({peak_note}; int8 counts the same multiply-adds):"), "",
              "| model | input | infer ms median | p90 | min | GFLOP/s | % fp32 peak |", "|---|---|---|---|---|---|---|"]
    for n, s in speed.items():  # fp32, int8, peer, then the same with "_spin"
        label = n.replace("_spin", ", spin").replace("peer", "peer: full-width YOLOv3-tiny 416x416 fp32 (random weights)")
        lines.append(f"| {label} | {s['input_hw'][1]}x{s['input_hw'][0]} | {s['infer_ms_median']} | "
                     f"{s['infer_ms_p90']} | {s['infer_ms_min']} | {_f(s.get('gflop_per_s'))} | "
                     f"{_f(s.get('pct_fp32_peak'))} |")
    if verifier:
        lines += ["", (f"The whole `detect()` of the int8 model (letterbox, inference, decoding, NMS, and the crop "
                  f"verifier on at most {verifier['max_boxes']} boxes above the card's threshold), with and without the "
                  f"verifier, interleaved on the same frames, 2 threads: median {verifier['with_ms_median']} ms "
                  f"against {verifier['without_ms_median']} ms (ratio {verifier['ratio']}); "
                  f"{verifier['boxes_per_frame']} boxes checked per frame.")]
    out_md.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def _verifier_cost(int8_path: Path, imgs: list) -> dict | None:
    """detect() with and without the card's crop verifier, interleaved (ms medians)."""
    on = OnnxDetector(int8_path, threads=2)
    if on.verifier is None:
        return None
    off = OnnxDetector(int8_path, threads=2, verifier=False)
    t = {"with": [], "without": []}
    boxes = []
    for r in range(N + 5):
        im = imgs[r % len(imgs)]
        for name, d in (("with", on), ("without", off)) if r % 2 else (("without", off), ("with", on)):
            t0 = time.perf_counter()
            det = d.detect(im)
            if r >= 5:
                t[name].append(1e3 * (time.perf_counter() - t0))
            if name == "without" and r >= 5:
                boxes.append(min(len(det), on.verifier.max_boxes))
    w, wo = float(np.median(t["with"])), float(np.median(t["without"]))
    return {"with_ms_median": round(w, 2), "without_ms_median": round(wo, 2), "ratio": round(w / wo, 3),
            "boxes_per_frame": round(float(np.mean(boxes)), 2), "max_boxes": on.verifier.max_boxes}


if __name__ == "__main__":
    sys.exit(main())
