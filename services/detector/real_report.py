"""Pictures of detections on real video: a mosaic of typical hits and one of typical failures.

Tiles are real frames with the label boxes (green) and the detections at the score
threshold (red for false boxes, yellow for hits, with class and score); each tile is a
crop of ``tile_px`` around the point of interest, enlarged when the target is small.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from services.detector.real_eval import _match_frame
from services.detector.real_video import load_video_labels

__all__ = ["pick_examples", "write_mosaics"]


def _frame_bgr(root: Path, sensor: str, video: str, index: int) -> np.ndarray:
    v = load_video_labels(root / sensor / f"{video}.json")
    cap = cv2.VideoCapture(str(v.video_path))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, bgr = cap.read()
    finally:
        cap.release()
    if not ok:
        raise FileNotFoundError(f"{v.video_path}: frame {index} could not be read")
    return bgr


def pick_examples(frames: list[dict], thr: float, n: int = 8, seed: int = 0) -> tuple[list, list]:
    """(hits, failures): lists of (frame dict, focus (x, y) px, kind) spread over videos and classes."""
    rng = np.random.default_rng(seed)
    hits, fails = [], []
    for f in frames:
        _, tps, _, di, gt_of = _match_frame(f, None, (0, 1e9), "iou", thr)
        for d, t, g in zip(di, tps, gt_of):
            b = f["det_boxes"][d]
            focus = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]))
            if t:
                ok = f["det_cls"][d] == f["gt_cls"][g]
                (hits if ok else fails).append((f, focus, "hit" if ok else "wrong class"))
            else:
                fails.append((f, focus, "false box"))
        matched = {g for g in gt_of if g >= 0}
        for g in range(len(f["gt_cls"])):
            if g not in matched:
                b = f["gt_boxes"][g]
                fails.append((f, (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])), "missed"))

    def spread(items):
        by_key: dict = {}
        for it in items:
            by_key.setdefault((it[0]["video_cls"], it[2]), []).append(it)
        keys = sorted(by_key)
        out = []
        while len(out) < n and any(by_key.values()):
            for k in keys:
                if by_key[k] and len(out) < n:
                    out.append(by_key[k].pop(int(rng.integers(len(by_key[k])))))
        return out

    return spread(hits), spread(fails)


def _tile(bgr, f, focus, kind, classes, thr, tile_px):
    h, w = bgr.shape[:2]
    img = bgr.copy()
    for b in f["gt_boxes"]:
        cv2.rectangle(img, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), (0, 200, 0), 1)
    keep = f["det_scores"] >= thr
    for b, s, c in zip(f["det_boxes"][keep], f["det_scores"][keep], f["det_cls"][keep]):
        cv2.rectangle(img, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), (0, 0, 255), 1)
        cv2.putText(img, f"{classes[int(c)]} {s:.2f}", (int(b[0]), max(int(b[1]) - 3, 8)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 255), 1, cv2.LINE_AA)
    half = tile_px // 2
    x0 = int(np.clip(focus[0] - half, 0, max(w - tile_px, 0)))
    y0 = int(np.clip(focus[1] - half, 0, max(h - tile_px, 0)))
    crop = img[y0:y0 + tile_px, x0:x0 + tile_px]
    crop = cv2.resize(crop, (2 * tile_px, 2 * tile_px), interpolation=cv2.INTER_NEAREST)
    cv2.putText(crop, f"{f['video']} #{f['frame']}: {kind}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                (255, 255, 255), 1, cv2.LINE_AA)
    return crop


def write_mosaics(frames: list[dict], root: str | Path, classes: list[str], thr: float, out_dir: str | Path,
                  sensor: str = "visible", n: int = 8, tile_px: int = 160) -> list[Path]:
    """Write ``hits.jpg`` and ``failures.jpg`` (4 tiles a row) under ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, items in zip(("hits", "failures"), pick_examples(frames, thr, n)):
        tiles = [_tile(_frame_bgr(Path(root), sensor, f["video"], f["frame"]), f, focus, kind, classes, thr, tile_px)
                 for f, focus, kind in items]
        if not tiles:
            continue
        while len(tiles) % 4:
            tiles.append(np.zeros_like(tiles[0]))
        rows = [np.hstack(tiles[i:i + 4]) for i in range(0, len(tiles), 4)]
        p = out / f"{name}.jpg"
        cv2.imwrite(str(p), np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
        paths.append(p)
    return paths
