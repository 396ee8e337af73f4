"""Detector evaluation on labelled real video: AP by class, distance and box height; false boxes.

Frames: every ``every``-th decoded frame of each named video (:mod:`services.detector.real_video`),
run through the runtime detector (the agent's own inference path). Ground truth is the
labels as they are (loose boxes on small targets). Matching, greedy by score:

* ``iou``: IoU >= 0.5 with the label box (COCO AP50);
* ``centre``: the detection's centre lies inside the label box (the labels are 17-25 px
  larger than the object in visible video, so a correct detection can miss IoU 0.5).

AP is COCO's 101-point AP; class-agnostic AP treats every class as one. Size bands use the
label box height in source pixels, as :data:`services.detector.evaluate.SIZE_BINS_PX`. At
the card's score threshold: recall, classification accuracy of matched detections,
unmatched detections (false boxes) per frame, and on airplane frames the share of frames
with a detection of a UAV class (``quadrotor``) or of any class but ``airplane``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from services.detector.evaluate import _iou, ap101
from services.detector.real_video import iter_labelled_frames, load_video_labels

__all__ = ["BANDS_PX", "UAV_CLASSES", "ap", "collect_cache", "collect_videos", "real_metrics", "threshold_sweep"]

BANDS_PX = {"8to16": (8, 16), "16to32": (16, 32), "ge32": (32, 1e9), "ge16": (16, 1e9), "all": (0, 1e9)}
UAV_CLASSES = ("quadrotor",)


def _similarity(det: np.ndarray, gt: np.ndarray, match: str) -> np.ndarray:
    """(D, G) match strength in [0, 1]; a pair matches at >= 0.5."""
    if len(det) == 0 or len(gt) == 0:
        return np.zeros((len(det), len(gt)))
    if match == "centre":
        c = 0.5 * (det[:, :2] + det[:, 2:])
        inside = ((c[:, None, 0] >= gt[None, :, 0]) & (c[:, None, 0] <= gt[None, :, 2])
                  & (c[:, None, 1] >= gt[None, :, 1]) & (c[:, None, 1] <= gt[None, :, 3]))
        # among several boxes containing the centre, the nearest centre wins
        gc = 0.5 * (gt[:, :2] + gt[:, 2:])
        d = np.linalg.norm(c[:, None] - gc[None], axis=-1)
        return np.where(inside, 0.5 + 0.5 / (1.0 + d), 0.0)
    return _iou(det, gt)


def _match_frame(f: dict, cls: int | None, band, match: str, min_score: float = 0.0):
    """Greedy matching in one frame -> (scores, is_tp, n_gt, det_idx, gt_idx_of_tp)."""
    gsel = np.ones(len(f["gt_cls"]), bool) if cls is None else f["gt_cls"] == cls
    dsel = f["det_scores"] >= min_score
    if cls is not None:
        dsel &= f["det_cls"] == cls
    gb = f["gt_boxes"][gsel]
    gh = gb[:, 3] - gb[:, 1]
    ign = (gh < band[0]) | (gh >= band[1])
    di = np.where(dsel)[0]
    di = di[np.argsort(-f["det_scores"][di], kind="stable")]
    sim = _similarity(f["det_boxes"][di], gb, match)
    taken = np.zeros(len(gb), bool)
    scores, tps, gt_of = [], [], []
    for r, d in enumerate(di):
        cand = np.where(~taken & ~ign)[0]
        j = cand[np.argmax(sim[r, cand])] if len(cand) else -1
        if j >= 0 and sim[r, j] >= 0.5:
            taken[j] = True
            scores.append(f["det_scores"][d])
            tps.append(1)
            gt_of.append(int(np.where(gsel)[0][j]))
            continue
        if ign.any() and sim[r, ign].max() >= 0.5:
            continue  # matched a label outside the band
        h = f["det_boxes"][d, 3] - f["det_boxes"][d, 1]
        if (h < band[0] or h >= band[1]) and band != (0, 1e9) and not (~ign).any():
            continue  # a detection outside the band, in a frame with no label in it
        scores.append(f["det_scores"][d])
        tps.append(0)
        gt_of.append(-1)
    return scores, tps, int((~ign).sum()), di, gt_of


def ap(frames: list[dict], cls: int | None = None, band=(0, 1e9), match: str = "iou") -> float | None:
    """COCO 101-point AP over frames (``cls`` None: class-agnostic); None without ground truth."""
    scores, tps, n_gt = [], [], 0
    for f in frames:
        s, t, n, _, _ = _match_frame(f, cls, band, match)
        scores += s
        tps += t
        n_gt += n
    v = ap101(scores, tps, n_gt)
    return None if v is None else round(v, 4)


def collect_videos(detector, root: str | Path, names: list[str], sensor: str = "visible", every: int = 5,
                   score_floor: float = 0.01, keep_frames: bool = False, progress=None) -> tuple[list[dict], dict]:
    """Run ``detector`` over every ``every``-th frame of the named videos -> (frames, timing)."""
    classes = list(detector.classes)
    frames, t_ms = [], []
    for n, name in enumerate(names):
        v = load_video_labels(Path(root) / sensor / f"{name}.json")
        for i, bgr in iter_labelled_frames(v, every):
            t0 = time.perf_counter()
            det = detector.detect(bgr, score_threshold=score_floor)
            t_ms.append(1e3 * (time.perf_counter() - t0))
            f = {"video": v.name, "frame": i, "video_cls": v.cls, "distance_bin": v.distance_bin,
                 "gt_boxes": v.boxes[i].reshape(-1, 4),
                 "gt_cls": np.array([classes.index(c) if c in classes else -1 for c in v.classes[i]], int),
                 "det_boxes": det.boxes_px, "det_scores": det.scores, "det_cls": det.class_ids}
            if keep_frames:
                f["bgr"] = bgr
            frames.append(f)
        if progress:
            progress(f"evaluated {n + 1}/{len(names)} {name} frames={len(frames)}")
    return frames, {"frames": len(frames), "detect_ms_median": round(float(np.median(t_ms)), 2) if t_ms else None}


def collect_cache(detector, cache_dir: str | Path, score_floor: float = 0.01) -> tuple[list[dict], dict]:
    """Run ``detector`` over a training-layout cache (an imported YOLO / COCO set) -> (frames, timing).

    A frame's ``video_cls`` is the class of most of its labels (``none`` without any), its
    ``distance_bin`` ``n/a``; boxes are mapped back to source pixels by the cache's ``scale``.
    """
    import json

    cache = Path(cache_dir)
    meta = json.loads((cache / "meta.json").read_text())
    recs = json.loads((cache / "labels.json").read_text())
    arr = np.load(cache / "frames.npy", mmap_mode="r")
    scale = float(meta.get("scale", 1.0))
    classes = list(detector.classes)
    frames, t_ms = [], []
    for k, rec in enumerate(recs):
        t0 = time.perf_counter()
        det = detector.detect(np.ascontiguousarray(arr[k]), score_threshold=score_floor)
        t_ms.append(1e3 * (time.perf_counter() - t0))
        names = [lab["cls"] for lab in rec["labels"]]
        frames.append({"video": str(rec.get("source", k)), "frame": k, "distance_bin": "n/a",
                       "video_cls": max(set(names), key=names.count) if names else "none",
                       "gt_boxes": np.array([lab["bbox_px"] for lab in rec["labels"]], float).reshape(-1, 4) * scale,
                       "gt_cls": np.array([classes.index(c) if c in classes else -1 for c in names], int),
                       "det_boxes": det.boxes_px, "det_scores": det.scores, "det_cls": det.class_ids})
    return frames, {"frames": len(frames), "detect_ms_median": round(float(np.median(t_ms)), 2) if t_ms else None}


def _at_threshold(frames: list[dict], thr: float, classes: list[str]) -> dict:
    n_gt = n_tp = n_cls_ok = n_fp_iou = n_fp_centre = 0
    for f in frames:
        _, t, n, di, gt_of = _match_frame(f, None, (0, 1e9), "iou", thr)
        n_gt += n
        n_tp += sum(t)
        n_fp_iou += len(t) - sum(t)
        n_cls_ok += sum(int(f["det_cls"][d] == f["gt_cls"][g]) for d, g in zip(di, gt_of) if g >= 0)
        _, tc, _, _, _ = _match_frame(f, None, (0, 1e9), "centre", thr)
        n_fp_centre += len(tc) - sum(tc)
    uav = [classes.index(c) for c in UAV_CLASSES if c in classes]
    air = classes.index("airplane") if "airplane" in classes else -1
    plane = [f for f in frames if f["video_cls"] == "airplane"]
    fired_uav = sum(bool(np.isin(f["det_cls"][f["det_scores"] >= thr], uav).any()) for f in plane)
    fired_other = sum(bool((f["det_cls"][f["det_scores"] >= thr] != air).any()) for f in plane)
    nf = max(len(frames), 1)
    return {"score_threshold": thr, "recall_iou50": round(n_tp / max(n_gt, 1), 4),
            "class_accuracy_matched": round(n_cls_ok / max(n_tp, 1), 4) if n_tp else None,
            "false_boxes_per_frame_iou50": round(n_fp_iou / nf, 4),
            "false_boxes_per_frame_centre": round(n_fp_centre / nf, 4),
            "airplane_frames": len(plane),
            "airplane_frames_called_uav": round(fired_uav / len(plane), 4) if plane else None,
            "airplane_frames_called_other": round(fired_other / len(plane), 4) if plane else None}


def real_metrics(frames: list[dict], classes: list[str], thr: float) -> dict:
    """Every real-footage figure from collected frames (see the module doc)."""
    out = {"frames": len(frames), "videos": len({f["video"] for f in frames}),
           "agnostic_ap50": {b: ap(frames, None, r) for b, r in BANDS_PX.items()},
           "agnostic_ap50_centre": {b: ap(frames, None, r, "centre") for b, r in BANDS_PX.items()},
           "per_class_ap50_ge16": {c: ap(frames, k, BANDS_PX["ge16"]) for k, c in enumerate(classes)},
           "per_class_ap50_all": {c: ap(frames, k) for k, c in enumerate(classes)},
           "by_distance": {}, "by_video_class": {}}
    for key, field in (("by_distance", "distance_bin"), ("by_video_class", "video_cls")):
        for v in sorted({f[field] for f in frames}):
            sub = [f for f in frames if f[field] == v]
            out[key][v] = {"frames": len(sub), "agnostic_ap50_ge16": ap(sub, None, BANDS_PX["ge16"]),
                           "agnostic_ap50_centre_ge16": ap(sub, None, BANDS_PX["ge16"], "centre"),
                           **_at_threshold(sub, thr, classes)}
    out["at_threshold"] = _at_threshold(frames, thr, classes)
    empty = [f for f in frames if len(f["gt_cls"]) == 0]
    out["frames_without_target"] = len(empty)
    return out


def threshold_sweep(frames: list[dict], classes: list[str], max_false_centre: float = 0.05,
                    thresholds=tuple(round(0.2 + 0.05 * i, 2) for i in range(11))) -> dict:
    """Figures at each score threshold, and the lowest whose centre-hit false boxes per frame are <= the limit."""
    rows = [_at_threshold(frames, t, classes) for t in thresholds]
    ok = [r["score_threshold"] for r in rows if r["false_boxes_per_frame_centre"] <= max_false_centre]
    return {"rule": f"lowest threshold with false_boxes_per_frame_centre <= {max_false_centre}",
            "chosen": min(ok) if ok else None, "rows": rows}
