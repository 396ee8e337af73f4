"""DeepSORT settings compared on real labelled video, replaying cached detections through the agent's pipeline.

The detector runs once per video (every frame; cached under ``--cache``); each candidate
setting then replays the cached detections through :func:`services.camera.evaluate.evaluate_video`
(appearance from the frames, the agent's NMS and tracker), so a setting costs a few seconds
per video. The study behind the shipped tracker settings (BENCHMARKS.md, "Tracking on real
video"): the split's tune videos, then every 4th training video as a check. Not run by
``make bench``.

Run: ``.venv/bin/python tests/benchmarks/_tracker_real.py --part tune
'[{}, {"max_age_s": 1.0}, {"duplicate_iou": 0.0, "kalman": {"meas_pos_frac": 0.05}}]'``
(each candidate: TrackerParams fields, ``kalman``: KalmanParams fields).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from services.camera.deepsort import Tracker, TrackerParams
from services.camera.deepsort.kalman_filter import KalmanParams
from services.camera.detector import OnnxDetector
from services.camera.evaluate import evaluate_video, load_video_labels
from services.detector.real_video import DEFAULT_ROOT, load_split

MODEL = Path(__file__).resolve().parents[2] / "deploy" / "models" / "uavfuse-yolov3-tiny-int8.onnx"


class _Recording:
    """The real detector, keeping every frame's detections (at the floor the evaluation asks for)."""

    def __init__(self, det):
        self.det, self.classes, self.score_threshold, self.out = det, det.classes, det.score_threshold, []

    def detect(self, bgr, score_threshold=None):
        d = self.det.detect(bgr, score_threshold=score_threshold)
        self.out.append(d)
        return d


class _Cached:
    """Replays recorded detections in frame order, cut at the score the caller asks for."""

    def __init__(self, det, frames):
        self.classes, self.score_threshold, self.frames, self.k = det.classes, det.score_threshold, frames, 0

    def detect(self, bgr, score_threshold=None):
        d = self.frames[self.k]
        self.k += 1
        keep = d.scores > (self.score_threshold if score_threshold is None else score_threshold)
        return replace(d, boxes_px=d.boxes_px[keep], scores=d.scores[keep], class_probs=d.class_probs[keep],
                       class_ids=d.class_ids[keep])


def _detections(det, tag: str, name: str, cache: Path) -> list:
    path = cache / f"{tag}_{name}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    rec = _Recording(det)
    labels = DEFAULT_ROOT / "visible" / f"{name}.json"
    evaluate_video(labels.with_suffix(".mp4"), load_video_labels(labels), rec)
    cache.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(rec.out))
    return rec.out


def score(det, tag: str, names: list[str], params: TrackerParams, cache: Path) -> dict:
    """Pooled IDF1, median IDF1 per video (IoU and centre-hit), switches per minute, median MOTA."""
    res = []
    for n in names:
        labels = DEFAULT_ROOT / "visible" / f"{n}.json"
        res.append(evaluate_video(labels.with_suffix(".mp4"), load_video_labels(labels),
                                  _Cached(det, _detections(det, tag, n, cache)), tracker=Tracker(params)))
    idtp, idfp, idfn = (sum(t[k] for t in res) for k in ("idtp", "idfp", "idfn"))
    minutes = sum(t["frames"] / t["fps"] for t in res) / 60
    return {"videos": len(res), "idf1": round(2 * idtp / max(2 * idtp + idfp + idfn, 1), 4),
            "idf1_median_video": round(float(np.median([t["idf1"] or 0 for t in res])), 4),
            "idf1_centre_hit_median_video": round(float(np.median([t["idf1_centre_hit"] or 0 for t in res])), 4),
            "id_switches_per_min": round(sum(t["id_switches"] for t in res) / minutes, 2),
            "mota_median_video": round(float(np.median([t["mota"] or 0 for t in res])), 4)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("candidates", help="JSON list of settings: TrackerParams fields, 'kalman': KalmanParams fields")
    ap.add_argument("--part", default="tune", choices=["tune", "train"], help="split part (train: every 4th video)")
    ap.add_argument("--model", default=str(MODEL))
    ap.add_argument("--cache", default="runs/track-tune", help="where each video's detections are kept")
    args = ap.parse_args(argv)
    if not (DEFAULT_ROOT / "visible").is_dir():
        print(f"no real videos at {DEFAULT_ROOT}: skipped")
        return 0
    names = load_split()[args.part]
    names = names[::4] if args.part == "train" else names
    det, tag = OnnxDetector(args.model, threads=1), Path(args.model).stem
    for c in json.loads(args.candidates):
        kalman = KalmanParams(**c.pop("kalman", {}))
        params = TrackerParams(**c, kalman=kalman)
        print(json.dumps({**c, "kalman": kalman.__dict__}), score(det, tag, names, params, Path(args.cache)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
