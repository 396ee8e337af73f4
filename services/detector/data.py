"""Training samples for the detector: augmented crops from rendered and real datasets, and anchors.

Frames are stored at the detector's working scale (see :mod:`simulators.frame_dataset`;
real video caches, :mod:`services.detector.real_video`, at their source size); several
datasets of different frame sizes train together (:class:`FrameStore`);
the network is fully convolutional, so it trains on ``crop_px`` square crops (most centred
near a target, some centred on mined hard negatives (background the model took for a
target, see :mod:`services.detector.hard_negatives`), the rest anywhere: sky, skyline, empty
frames) and runs on the whole letterboxed frame. Augmentation: crop position, scale jitter, horizontal flip, exposure
and colour gain jitter. Boxes are in crop pixels; targets that are not ``detectable``
become ignore regions.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from services.detector.classes import DETECTOR_CLASSES
from simulators.frame_dataset import load_labels

__all__ = ["CropDataset", "FrameStore", "collate", "kmeans_anchors"]


class FrameStore:
    """Frames of several dataset directories behind one index (``store[k]``: (h, w, 3) uint8 BGR).

    Each directory's ``frames.npy`` is memory-mapped; ``source_of[k]`` says which directory
    frame ``k`` comes from (frame sizes may differ between directories).
    """

    def __init__(self, arrays: list[np.ndarray]):
        self.arrays = arrays
        self.offsets = np.cumsum([0] + [len(a) for a in arrays])
        self.source_of = np.repeat(np.arange(len(arrays)), [len(a) for a in arrays])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, k: int) -> np.ndarray:
        s = int(self.source_of[k])
        return self.arrays[s][int(k - self.offsets[s])]


class CropDataset(torch.utils.data.Dataset):
    """Random augmented crops; ``len`` is the number of crops per epoch.

    ``repeats`` (one integer per directory, default all 1) weights the sources: a directory
    with 2 is drawn twice per epoch (mixing a small rendered set with a larger real one).
    A crop is centred near a target with probability ``target_fraction``, near a hard
    negative (``hard_negatives``: (N, 5) rows ``[frame, cx_px, cy_px, h_px, score]``,
    working-scale pixels, set by the trainer) with ``hard_fraction`` once there are any,
    and anywhere otherwise.
    """

    def __init__(self, data_dir: str | Path | list, crop_px: int = 256, crops_per_frame: int = 2, seed: int = 0,
                 scale_jitter=(0.7, 1.4), augment: bool = True, target_fraction: float = 0.7,
                 hard_fraction: float = 0.0, classes: tuple[str, ...] = DETECTOR_CLASSES,
                 repeats: tuple[int, ...] | None = None):
        dirs = list(data_dir) if isinstance(data_dir, (list, tuple)) else [data_dir]
        repeats = tuple(repeats) if repeats is not None else (1,) * len(dirs)
        if len(repeats) != len(dirs) or min(repeats) < 1:
            raise ValueError(f"repeats {repeats}: one integer >= 1 per data directory ({len(dirs)})")
        self.records, arrays, scales, reps = [], [], [], []
        for d, r in zip(dirs, repeats):
            meta, recs = load_labels(d)
            arrays.append(np.load(Path(d) / "frames.npy", mmap_mode="r"))
            if len(arrays[-1]) != len(recs):
                raise ValueError(f"{d}: {len(arrays[-1])} frames but {len(recs)} label records")
            self.records += recs
            scales += [float(meta["scale"])] * len(recs)
            reps += [int(r)] * len(recs)
        self.meta = {"sources": [str(d) for d in dirs]}
        self.frames = FrameStore(arrays)
        self.order = np.repeat(np.arange(len(self.records)), reps)  # epoch slot -> frame (a repeated source twice)
        self.classes = tuple(classes)
        self.crop = crop_px
        self.cpf = crops_per_frame
        self.rng = np.random.default_rng(seed)
        self.jitter = scale_jitter
        self.augment = augment
        self.target_fraction = float(target_fraction)
        self.hard_fraction = float(hard_fraction)
        self.hard_negatives = np.zeros((0, 5))
        self.boxes = []
        for rec, scale in zip(self.records, scales):
            b = [(self.classes.index(lab["cls"]), *(np.asarray(lab["bbox_px"]) * scale), lab["detectable"])
                 for lab in rec["labels"]]
            self.boxes.append(np.array(b, np.float32).reshape(-1, 6))

    def __len__(self) -> int:
        return len(self.order) * self.cpf

    def __getitem__(self, idx: int):
        k = int(self.order[idx % len(self.order)])
        img = self.frames[k]
        boxes = self.boxes[k]
        rng = self.rng
        H, W = img.shape[:2]
        s = float(np.exp(rng.uniform(*np.log(self.jitter)))) if self.augment else 1.0
        win = self.crop / s  # crop window in frame pixels
        u = rng.random()
        hard = len(self.hard_negatives) and self.target_fraction <= u < self.target_fraction + self.hard_fraction
        if hard:
            hn = self.hard_negatives[rng.integers(len(self.hard_negatives))]
            k = int(hn[0])
            img, boxes = self.frames[k], self.boxes[k]
            x0 = hn[1] - rng.uniform(0.2, 0.8) * win
            y0 = hn[2] - rng.uniform(0.2, 0.8) * win
        elif len(boxes) and u < self.target_fraction:
            b = boxes[rng.integers(len(boxes))]
            # a large target is shrunk to fit the crop whole (inference sees it whole)
            s = min(s, 0.85 * self.crop / max(b[3] - b[1], b[4] - b[2], 1.0))
            win = self.crop / s
            cx, cy = 0.5 * (b[1] + b[3]), 0.5 * (b[2] + b[4])
            x0 = cx - rng.uniform(0.1, 0.9) * win
            y0 = cy - rng.uniform(0.1, 0.9) * win
            x0 = float(np.clip(x0, min(b[1], b[3] - win), max(b[1], b[3] - win))) if win > b[3] - b[1] else x0
            y0 = float(np.clip(y0, min(b[2], b[4] - win), max(b[2], b[4] - win))) if win > b[4] - b[2] else y0
        else:
            x0, y0 = rng.uniform(-0.1 * win, max(W - 0.9 * win, 1)), rng.uniform(-0.1 * win, max(H - 0.9 * win, 1))
        M = np.array([[s, 0, -x0 * s], [0, s, -y0 * s]], np.float32)
        out = cv2.warpAffine(np.ascontiguousarray(img), M, (self.crop, self.crop), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=(114, 114, 114))
        bx = boxes.copy()
        bx[:, [1, 3]] = (bx[:, [1, 3]] - x0) * s
        bx[:, [2, 4]] = (bx[:, [2, 4]] - y0) * s
        if self.augment and rng.random() < 0.5:
            out = out[:, ::-1]
            bx[:, [1, 3]] = self.crop - bx[:, [3, 1]]
        if self.augment:
            gain = rng.uniform(0.75, 1.25) * rng.uniform(0.92, 1.08, 3)
            out = np.clip(out.astype(np.float32) * gain + rng.uniform(-8, 8), 0, 255)
        full_area = (bx[:, 3] - bx[:, 1]) * (bx[:, 4] - bx[:, 2])
        clipped = bx.copy()
        clipped[:, 1:5] = np.clip(bx[:, 1:5], 0, self.crop)
        area = (clipped[:, 3] - clipped[:, 1]) * (clipped[:, 4] - clipped[:, 2])
        keep = area > 0.4 * np.maximum(full_area, 1e-6)
        clipped = clipped[keep]
        x = torch.from_numpy(np.ascontiguousarray(np.asarray(out, np.float32)[..., ::-1].transpose(2, 0, 1)) / 255.0)
        pos = clipped[clipped[:, 5] > 0.5][:, :5]
        ign = clipped[clipped[:, 5] < 0.5][:, 1:5]
        return x, torch.from_numpy(pos), torch.from_numpy(ign)


def collate(batch):
    """Stack images; targets (M, 6) [i, cls, x1, y1, x2, y2] and ignores (K, 5) [i, x1..y2]."""
    xs, ts, igs = [], [], []
    for i, (x, t, g) in enumerate(batch):
        xs.append(x)
        ts.append(torch.cat([torch.full((len(t), 1), float(i)), t], 1))
        igs.append(torch.cat([torch.full((len(g), 1), float(i)), g], 1))
    return torch.stack(xs), torch.cat(ts).float(), torch.cat(igs).float()


def kmeans_anchors(wh: np.ndarray, k: int = 9, seed: int = 0, iters: int = 50) -> np.ndarray:
    """YOLOv3 anchors: k-means of box (w, h) with 1 - IoU distance; (k, 2) sorted by area."""
    rng = np.random.default_rng(seed)
    wh = np.asarray(wh, float).reshape(-1, 2)
    if len(wh) == 0:
        wh = np.array([[4.0, 3.0], [16.0, 8.0], [64.0, 32.0]])
    if len(wh) < 2 * k:  # too few boxes (smoke runs): spread copies over scale
        wh = np.vstack([wh * f for f in np.geomspace(0.5, 2.0, 2 * k)])
    c = wh[rng.choice(len(wh), k, replace=False)]
    for _ in range(iters):
        inter = np.minimum(wh[:, None], c[None]).prod(-1)
        iou = inter / (wh.prod(-1)[:, None] + c.prod(-1)[None] - inter)
        a = iou.argmax(1)
        new = np.array([np.median(wh[a == j], 0) if np.any(a == j) else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    return c[np.argsort(c.prod(-1))]
