"""Held-out evaluation of the detector: COCO-style AP by size and light, class confusion, timing.

The held-out set is rendered with a different seed from the training set (and never
trained on). Every drawn target is ground truth, including those lost in noise, so AP in
poor light shows what the physics allows; a ``detectable`` variant ignores targets whose
contrast-to-noise is below 1 (they neither count as misses nor make hits false).

AP is COCO's: greedy matching by score at an IoU threshold, 101-point interpolated
precision envelope, averaged over the classes present (``ap50``) and over IoU 0.50:0.95
(``ap50_95``). Size bins use the ground-truth box height in source pixels; outside a bin
ground truths are ignored and unmatched detections of that size are not counted (COCO's
area ranges). The confusion matrix matches detections (score >= the card's threshold) to
ground truth class-agnostically at IoU 0.5.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from services.detector.classes import DETECTOR_CLASSES

__all__ = [
    "SIZE_BINS_PX",
    "ap101",
    "average_precision",
    "evaluate_checkpoint",
    "evaluate_onnx",
    "heldout_dir",
    "update_card",
]

SIZE_BINS_PX = {"lt8": (0, 8), "8to16": (8, 16), "16to32": (16, 32), "ge32": (32, 1e9), "ge16": (16, 1e9),
                "all": (0, 1e9)}
IOU_THRESHOLDS = np.round(np.arange(0.5, 0.96, 0.05), 2)


def heldout_dir(out_dir: str | Path, frames: int, seed: int) -> Path:
    d = Path(out_dir) / "data" / f"eval_seed{seed}_n{frames}"
    if not (d / "meta.json").exists():
        from simulators.frame_dataset import build_dataset

        build_dataset(d, frames, seed, store="jpeg", frames_per_camera=4)
    return d


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    aa = (a[:, 2:] - a[:, :2]).prod(-1)
    ab = (b[:, 2:] - b[:, :2]).prod(-1)
    return inter / (aa[:, None] + ab[None] - inter + 1e-9)


def ap101(scores: list[float], tps: list[int], n_gt: int) -> float | None:
    """COCO's 101-point interpolated AP from scored matches (``tps``: 1 hit, 0 false); None without ground truth."""
    if n_gt == 0:
        return None
    if not scores:
        return 0.0
    o = np.argsort(-np.asarray(scores), kind="stable")
    tp = np.cumsum(np.asarray(tps)[o])
    fp = np.cumsum(1 - np.asarray(tps)[o])
    rec = tp / n_gt
    prec = tp / np.maximum(tp + fp, 1e-9)
    prec = np.maximum.accumulate(prec[::-1])[::-1]
    r = np.linspace(0, 1, 101)
    idx = np.searchsorted(rec, r, side="left")
    return float(np.mean(np.where(idx < len(prec), prec[np.minimum(idx, len(prec) - 1)], 0.0)))


def average_precision(frames: list[dict], cls_id: int, iou_thr: float, size=(0, 1e9),
                      detectable_only: bool = False) -> float | None:
    """COCO AP of one class over frames.

    ``frames``: dicts with ``gt_boxes`` (G, 4), ``gt_cls`` (G,), ``gt_detectable`` (G,),
    ``det_boxes`` (D, 4), ``det_scores`` (D,), ``det_cls`` (D,). Returns None without ground truth.
    """
    scores, tps, n_gt = [], [], 0
    for f in frames:
        g = f["gt_cls"] == cls_id
        gb = f["gt_boxes"][g]
        gh = gb[:, 3] - gb[:, 1]
        ign = (gh < size[0]) | (gh >= size[1])
        if detectable_only:
            ign |= ~f["gt_detectable"][g]
        n_gt += int((~ign).sum())
        d = f["det_cls"] == cls_id
        db, ds = f["det_boxes"][d], f["det_scores"][d]
        order = np.argsort(-ds)
        db, ds = db[order], ds[order]
        iou = _iou(db, gb)
        taken = np.zeros(len(gb), bool)
        for i in range(len(db)):
            cand = np.where(~taken & ~ign)[0]
            j = cand[np.argmax(iou[i, cand])] if len(cand) else -1
            if j >= 0 and iou[i, j] >= iou_thr:
                taken[j] = True
                scores.append(ds[i])
                tps.append(1)
                continue
            cand = np.where(ign)[0]
            if len(cand) and iou[i, cand].max() >= iou_thr:
                continue  # matched an ignored ground truth
            h = db[i, 3] - db[i, 1]
            if h < size[0] or h >= size[1]:
                continue  # a detection outside the size range
            scores.append(ds[i])
            tps.append(0)
    return ap101(scores, tps, n_gt)


def _map_all(frames, iou_thrs, size, detectable_only=False, n_classes: int = len(DETECTOR_CLASSES)) -> float | None:
    vals = []
    for t in iou_thrs:
        aps = [average_precision(frames, c, t, size, detectable_only) for c in range(n_classes)]
        aps = [a for a in aps if a is not None]
        if aps:
            vals.append(np.mean(aps))
    return round(float(np.mean(vals)), 4) if vals else None


def _confusion(frames, score_thr: float, classes=DETECTOR_CLASSES) -> dict:
    labels = list(classes)
    m = np.zeros((len(labels) + 1, len(labels) + 1), int)  # rows gt (+background), cols pred (+missed)
    for f in frames:
        keep = f["det_scores"] >= score_thr
        db, dc = f["det_boxes"][keep], f["det_cls"][keep]
        gb, gc = f["gt_boxes"], f["gt_cls"]
        iou = _iou(gb, db)
        used = np.zeros(len(db), bool)
        for g in np.argsort(-(gb[:, 3] - gb[:, 1])):
            cand = np.where(~used)[0]
            if len(cand) and iou[g, cand].max() >= 0.5:
                j = cand[np.argmax(iou[g, cand])]
                used[j] = True
                m[gc[g], dc[j]] += 1
            else:
                m[gc[g], -1] += 1
        for j in np.where(~used)[0]:
            m[-1, dc[j]] += 1
    return {"rows_gt": labels + ["background"], "cols_pred": labels + ["missed"], "matrix": m.tolist()}


def collect(detector, data_dir: str | Path, score_threshold: float = 0.01, limit: int | None = None):
    """Run ``detector`` over a held-out dataset; returns (frames, records, timing)."""
    from simulators.frame_dataset import load_labels

    _, recs = load_labels(data_dir)
    frames, t_infer, t_total = [], [], []
    for k, rec in enumerate(recs[:limit]):
        bgr = cv2.imread(str(Path(data_dir) / "frames" / f"{k:05d}.jpg"), cv2.IMREAD_COLOR)
        t0 = time.perf_counter()
        blob, _, _ = detector.preprocess(bgr)
        t1 = time.perf_counter()
        detector.infer(blob)
        t_infer.append(time.perf_counter() - t1)
        t2 = time.perf_counter()
        det = detector.detect(bgr, score_threshold=score_threshold)
        t_total.append(time.perf_counter() - t2 + (t1 - t0) * 0)
        labs = rec["labels"]
        frames.append({
            "light": rec["light"],
            "gt_boxes": np.array([lab["bbox_px"] for lab in labs], float).reshape(-1, 4),
            "gt_cls": np.array([list(detector.classes).index(lab["cls"]) for lab in labs], int),
            "gt_detectable": np.array([lab["detectable"] for lab in labs], bool),
            "det_boxes": det.boxes_px, "det_scores": det.scores, "det_cls": det.class_ids})
    timing = {"infer_ms_median": round(1e3 * float(np.median(t_infer)), 2),
              "detect_ms_median": round(1e3 * float(np.median(t_total)), 2), "frames": len(frames)}
    return frames, recs, timing


def metrics_from(frames: list[dict], score_thr: float = 0.25, classes=DETECTOR_CLASSES) -> dict:
    """All held-out metrics from collected frames (class ids index ``classes``)."""
    n = len(classes)

    def _map(frames, iou_thrs, size, detectable_only=False):
        return _map_all(frames, iou_thrs, size, detectable_only, n)

    out = {"by_size": {}, "by_light": {}, "by_light_size": {}}
    for name, size in SIZE_BINS_PX.items():
        out["by_size"][name] = {"ap50": _map(frames, [0.5], size), "ap50_95": _map(frames, IOU_THRESHOLDS, size),
                                "n_gt": int(sum(((f["gt_boxes"][:, 3] - f["gt_boxes"][:, 1] >= size[0]) &
                                                 (f["gt_boxes"][:, 3] - f["gt_boxes"][:, 1] < size[1])).sum()
                                                for f in frames))}
    for light in ("day", "dusk", "night"):
        sub = [f for f in frames if f["light"] == light]
        out["by_light"][light] = {"frames": len(sub), "ap50": _map(sub, [0.5], (0, 1e9)),
                                  "ap50_95": _map(sub, IOU_THRESHOLDS, (0, 1e9)),
                                  "ap50_detectable_only": _map(sub, [0.5], (0, 1e9), True),
                                  "n_gt": int(sum(len(f["gt_cls"]) for f in sub)),
                                  "n_detectable": int(sum(f["gt_detectable"].sum() for f in sub))}
        out["by_light_size"][light] = {name: _map(sub, [0.5], SIZE_BINS_PX[name]) for name in ("lt8", "8to16", "ge16")}
    day = [f for f in frames if f["light"] == "day"]
    out["confusion_all"] = _confusion(frames, score_thr, classes)
    out["confusion_day_ge16"] = _confusion(
        [{**f, "gt_boxes": f["gt_boxes"][m], "gt_cls": f["gt_cls"][m]} for f in day
         for m in [(f["gt_boxes"][:, 3] - f["gt_boxes"][:, 1]) >= 16]], score_thr, classes)
    out["summary"] = {"ap50_day_ge16px": _map(day, [0.5], SIZE_BINS_PX["ge16"]),
                      "ap50_95_day_ge16px": _map(day, IOU_THRESHOLDS, SIZE_BINS_PX["ge16"]),
                      "ap50_all": out["by_size"]["all"]["ap50"], "ap50_95_all": out["by_size"]["all"]["ap50_95"],
                      "ap50_night": out["by_light"]["night"]["ap50"], "ap50_dusk": out["by_light"]["dusk"]["ap50"],
                      "ap50_day": out["by_light"]["day"]["ap50"]}
    return out


def evaluate_onnx(model_path: str | Path, data_dir: str | Path, threads: int = 2, limit: int | None = None) -> dict:
    from services.camera.detector import OnnxDetector

    det = OnnxDetector(model_path, threads=threads)
    frames, _, timing = collect(det, data_dir, limit=limit)
    m = metrics_from(frames, det.score_threshold, tuple(det.classes))
    meta = json.loads((Path(data_dir) / "meta.json").read_text())
    m["heldout"] = {"dir": str(data_dir), "seed": meta["seed"], "frames": len(frames)}
    m["timing"] = timing
    m["model"] = Path(model_path).name
    return m


def evaluate_checkpoint(ckpt: str | Path, cfg) -> dict:
    """Export a checkpoint to ONNX in its run directory and evaluate it on the held-out set."""
    from services.detector.export import export_onnx

    onnx_path = Path(cfg.out_dir) / "eval_model.onnx"
    export_onnx(ckpt, onnx_path)
    return evaluate_onnx(onnx_path, heldout_dir(cfg.out_dir, cfg.eval_frames, cfg.eval_seed), threads=cfg.threads)


def update_card(model_path: str | Path, metrics: dict, key: str | None = None) -> Path:
    """Store metrics in the model card (under ``metrics[key]``, default the model's precision)."""
    from services.camera.detector import card_path_for

    p = card_path_for(model_path)
    card = json.loads(p.read_text())
    key = key or ("int8" if "int8" in Path(model_path).name else "fp32")
    card.setdefault("metrics", {})[key] = metrics
    p.write_text(json.dumps(card, indent=1))
    return p
