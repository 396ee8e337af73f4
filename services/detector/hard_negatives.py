"""Hard-negative mining (bootstrapping) for the detector's background crops.

Most of a letterboxed frame is sky, skyline and weather; a model trained on crops centred
near targets plus uniform random crops sees few of the background patches that fool it.
During training the current model (its weight average) is run over a random subset of
the *training* frames (never the held-out set); confident predictions that overlap no
labelled box (positive or ignore region) are background it gets wrong, and their centres
become crop centres for a share of the next crops (Sung and Poggio's bootstrapping,
Felzenszwalb's hard-negative mining).
"""

from __future__ import annotations

import numpy as np
import torch

from services.camera.detector import decode_raw_heads
from services.detector.loss import box_iou

__all__ = ["mine_hard_negatives"]


def _pad_batch(frames_bgr: list[np.ndarray], pad_value: int = 114) -> np.ndarray:
    """Frames (of any sizes) top-left on one grey canvas, each side a multiple of 32: (B, H, W, 3)."""
    H = -(-max(f.shape[0] for f in frames_bgr) // 32) * 32
    W = -(-max(f.shape[1] for f in frames_bgr) // 32) * 32
    out = np.full((len(frames_bgr), H, W, 3), pad_value, np.uint8)
    for i, f in enumerate(frames_bgr):
        out[i, :f.shape[0], :f.shape[1]] = f
    return out


@torch.no_grad()
def mine_hard_negatives(model: torch.nn.Module, frames_bgr: np.ndarray, boxes: list[np.ndarray],
                        frame_idx: np.ndarray, anchors_px: np.ndarray, n_classes: int,
                        min_score: float = 0.1, max_iou: float = 0.1, per_frame: int = 3,
                        batch: int = 8) -> np.ndarray:
    """Confident false detections of ``model`` on training frames.

    Parameters
    ----------
    model : the detector (put in eval mode here; the caller restores train mode).
    frames_bgr : indexable, ``frames_bgr[k]`` an (h, w, 3) uint8 BGR frame at the working scale
        (sizes may differ between frames).
    boxes : per frame (G, 6) rows ``[class, x1, y1, x2, y2, detectable]``, working-scale pixels;
        every row (detectable or not) counts as a labelled object.
    frame_idx : (K,) int, which frames to mine.
    anchors_px : (9, 2) anchors (w, h), input pixels.
    min_score : objectness x best class sigmoid above which a prediction counts.
    max_iou : a prediction overlapping any labelled box by more than this is not a negative.
    per_frame : at most this many negatives per frame (highest scores, greedy NMS at IoU 0.3).

    Returns
    -------
    (N, 5) float array of ``[frame, cx_px, cy_px, h_px, score]``, working-scale pixels.
    """
    model.eval()
    out: list[list[float]] = []
    idx = np.asarray(frame_idx, int)
    for start in range(0, len(idx), batch):
        ks = idx[start:start + batch]
        imgs = _pad_batch([np.ascontiguousarray(frames_bgr[k]) for k in ks])
        x = torch.from_numpy(np.ascontiguousarray(imgs[..., ::-1].transpose(0, 3, 1, 2))).float() / 255.0
        heads = [h.numpy() for h in model(x)]
        for i, k in enumerate(ks):
            b, obj, cls = decode_raw_heads(heads, anchors_px, x.shape[2], n_classes, min_score, image_index=i)
            if not len(b):
                continue
            score = obj * cls.max(1)
            keep = score > min_score
            b, score = b[keep], score[keep]
            lab = boxes[k][:, 1:5]
            if len(b) and len(lab):
                iou = box_iou(torch.from_numpy(b).float(), torch.from_numpy(lab).float()).numpy()
                free = iou.max(1) <= max_iou
                b, score = b[free], score[free]
            chosen: list[int] = []
            for j in np.argsort(-score):
                if len(chosen) >= per_frame:
                    break
                if chosen and box_iou(torch.from_numpy(b[[j]]).float(),
                                      torch.from_numpy(b[chosen]).float()).max() > 0.3:
                    continue
                chosen.append(int(j))
            for j in chosen:
                x1, y1, x2, y2 = b[j]
                out.append([float(k), 0.5 * (x1 + x2), 0.5 * (y1 + y2), max(y2 - y1, 1.0), float(score[j])])
    return np.asarray(out, np.float64).reshape(-1, 5)
