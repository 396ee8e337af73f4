"""Real labelled videos as detector data: the whole-video split, frame sampling, the training cache.

The videos are the drone-videos development set (``../shared/data/drone-videos/``, see its
README): one ``NAME.mp4`` and ``NAME.json`` per video, boxes per decoded frame in pixels,
edge-style continuous coordinates (pixel j spans [j, j + 1]). Its classes map to the
detector's: ``drone`` -> ``quadrotor``; ``bird``, ``helicopter`` and ``airplane`` keep their names.

The split is by whole video, stratified by (class, distance bin): within a stratum the
videos are ordered by the SHA-256 of ``SPLIT_SALT + name``; the first
``max(1, round(VAL_FRACTION * n))`` go to ``val`` (reported, never tuned on), the next
``round(TUNE_FRACTION * n)`` to ``tune`` (thresholds and recipe choices), the rest to
``train``. It is stored in ``services/detector/splits/`` so every figure can be reproduced.

The training cache is the layout :class:`services.detector.data.CropDataset` reads:
``meta.json`` (``scale`` 1.0, ``kind`` ``video``), ``labels.json`` (one record per sampled
frame: ``labels`` with ``cls``, ``bbox_px`` (source pixels) and ``detectable``, ``light``,
``video``, ``frame``) and ``frames.npy`` ((N, H, W, 3) uint8 BGR at the source size).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "CLASS_MAP",
    "DEFAULT_ROOT",
    "SPLIT_PATH",
    "VideoLabels",
    "build_video_cache",
    "iter_labelled_frames",
    "load_split",
    "load_video_labels",
    "make_split",
]

DEFAULT_ROOT = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "drone-videos"
SPLIT_PATH = Path(__file__).with_name("splits") / "drone-videos-visible-v1.json"
IR_SPLIT_PATH = SPLIT_PATH.with_name("drone-videos-ir-v1.json")  # the thermal videos, same rule
SPLIT_SALT = "uavfuse-detector-split-v1/"
VAL_FRACTION = 0.25
TUNE_FRACTION = 0.1
CLASS_MAP = {"drone": "quadrotor", "bird": "bird", "helicopter": "helicopter", "airplane": "airplane"}


class VideoLabels:
    """One labelled video: its class, distance bin and per-frame boxes.

    ``boxes[i]`` : (K, 4) float x1 y1 x2 y2 source pixels (edge-style) of every labelled
    target in decoded frame ``i``; ``classes[i]`` : the K detector class names.
    """

    def __init__(self, path: Path, meta: dict):
        self.path = path
        self.name = str(meta["video"])
        self.video_path = path.with_name(meta["file"])
        self.cls = CLASS_MAP[meta["class"]]
        self.distance_bin = str(meta["distance_bin"])
        self.size_wh = (int(meta["width"]), int(meta["height"]))
        self.n_frames = int(meta["frames"])
        self.boxes: list[np.ndarray] = []
        self.classes: list[list[str]] = []
        per_class = {meta["class"]: meta["boxes"], **(meta.get("other_boxes") or {})}
        for i in range(self.n_frames):
            b, c = [], []
            for name, rows in per_class.items():
                row = rows[i] if i < len(rows) else None
                if row is None:
                    continue
                if (len(row) - 1) % 4 or int(row[0]) != i:
                    raise ValueError(f"{path}: frame {i}: malformed box row")
                xy = np.asarray(row[1:], float).reshape(-1, 4)
                if not np.all(np.isfinite(xy)) or np.any(xy[:, 2:] <= xy[:, :2]):
                    raise ValueError(f"{path}: frame {i}: box not finite or not x2 > x1, y2 > y1")
                b.append(xy)
                c += [CLASS_MAP[name]] * len(xy)
            self.boxes.append(np.vstack(b) if b else np.zeros((0, 4)))
            self.classes.append(c)


def load_video_labels(json_path: str | Path) -> VideoLabels:
    p = Path(json_path)
    return VideoLabels(p, json.loads(p.read_text()))


def _videos(root: Path, sensor: str) -> list[Path]:
    return sorted((root / sensor).glob("*.json"))


def make_split(root: str | Path = DEFAULT_ROOT, sensor: str = "visible") -> dict:
    """The stratified whole-video split of ``root/sensor`` (deterministic; see the module doc)."""
    strata: dict[tuple[str, str], list[str]] = {}
    for p in _videos(Path(root), sensor):
        m = json.loads(p.read_text())
        strata.setdefault((m["class"], m["distance_bin"]), []).append(m["video"])
    train, tune, val = [], [], []
    for key in sorted(strata):
        names = sorted(strata[key], key=lambda n: hashlib.sha256((SPLIT_SALT + n).encode()).hexdigest())
        k = max(1, round(VAL_FRACTION * len(names)))
        m = k + round(TUNE_FRACTION * len(names))
        val += names[:k]
        tune += names[k:m]
        train += names[m:]
    return {"sensor": sensor, "rule": f"per (class, distance bin), ordered by sha256('{SPLIT_SALT}' + name): "
            f"first max(1, round({VAL_FRACTION} n)) to val, next round({TUNE_FRACTION} n) to tune, rest to train",
            "train": sorted(train), "tune": sorted(tune), "val": sorted(val)}


def load_split(path: str | Path = SPLIT_PATH) -> dict:
    return json.loads(Path(path).read_text())


def iter_labelled_frames(video: VideoLabels, every: int = 5, offset: int = 0) -> Iterator[tuple[int, np.ndarray]]:
    """(frame index, BGR frame) for every ``every``-th decoded frame from ``offset``."""
    cap = cv2.VideoCapture(str(video.video_path))
    if not cap.isOpened():
        raise FileNotFoundError(f"cannot open video {video.video_path}")
    try:
        i = 0
        while True:
            ok = cap.grab()
            if not ok:
                break
            if i >= offset and (i - offset) % every == 0:
                ok, frame = cap.retrieve()
                if not ok:
                    break
                yield i, frame
            i += 1
    finally:
        cap.release()


def build_video_cache(out_dir: str | Path, root: str | Path, names: list[str], sensor: str = "visible",
                      every: int = 6, progress=None) -> Path:
    """Sample every ``every``-th frame of the named videos into a training cache (see the module doc)."""
    out = Path(out_dir)
    if (out / "meta.json").exists():
        return out
    out.mkdir(parents=True, exist_ok=True)
    vids = [load_video_labels(Path(root) / sensor / f"{n}.json") for n in names]
    sizes = {v.size_wh for v in vids}
    if len(sizes) != 1:
        raise ValueError(f"videos of different sizes in one cache: {sorted(sizes)}")
    w, h = sizes.pop()
    n_total = sum(len(range(0, v.n_frames, every)) for v in vids)
    frames = np.lib.format.open_memmap(out / "frames.npy", mode="w+", dtype=np.uint8, shape=(n_total, h, w, 3))
    records, k = [], 0
    for j, v in enumerate(vids):
        for i, bgr in iter_labelled_frames(v, every):
            if bgr.shape[:2] != (h, w) or k >= n_total:
                raise ValueError(f"{v.video_path}: frame {i} has shape {bgr.shape} (expected {h}x{w})")
            frames[k] = bgr
            records.append({"labels": [{"cls": c, "bbox_px": b.tolist(), "detectable": True}
                                       for b, c in zip(v.boxes[i], v.classes[i])],
                            "light": "day", "weather": "real", "video": v.name, "frame": i})
            k += 1
        if progress:
            progress(f"video cache {j + 1}/{len(vids)} {v.name} frames={k}")
    frames.flush()
    del frames
    if k != n_total:  # a video decoded fewer frames than its label file says: keep what was decoded
        arr = np.load(out / "frames.npy", mmap_mode="r")[:k]
        np.save(out / "frames_tmp.npy", arr)
        (out / "frames_tmp.npy").replace(out / "frames.npy")
    (out / "labels.json").write_text(json.dumps(records))
    (out / "meta.json").write_text(json.dumps({"version": 1, "kind": "video", "sensor": sensor, "scale": 1.0,
                                               "source_size": [w, h], "frames": k, "every": every,
                                               "videos": names, "root": str(root)}))
    return out
