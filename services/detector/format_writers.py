"""Datasets out: YOLO folders and COCO JSON from :class:`services.detector.formats.LabelledImage` items.

The inverse of the readers in :mod:`services.detector.formats` (round-trip tested): boxes are
edge-style pixels in, normalised ``cls cx cy w h`` rows (7 decimals) or COCO ``[x, y, w, h]``
pixels out. ``uavfuse sim render --labels yolo|coco`` writes its frames' labels through here.
"""

from __future__ import annotations

import json
import os
import shutil
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from services.detector.formats import DETECTOR_CLASSES, LabelledImage

__all__ = ["write_coco", "write_yolo"]


def _place(src: Path, dst: Path) -> None:
    """Hard-link ``src`` at ``dst`` (a copy across file systems)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def write_yolo(images: Sequence[LabelledImage], out_dir: str | Path, split: str = "train",
               names: Sequence[str] = DETECTOR_CLASSES, stems: Sequence[str] | None = None) -> Path:
    """Write an Ultralytics YOLO dataset: ``images/<split>/`` (hard links), ``labels/<split>/*.txt``, ``data.yaml``.

    ``stems``: one unique file stem per image (default the image's own stem). Returns the yaml's path.
    """
    out = Path(out_dir).resolve()
    stems = list(stems) if stems is not None else [i.image_path.stem for i in images]
    dup = [s for s, c in Counter(stems).items() if c > 1]
    if dup:
        raise ValueError(f"image stems must be unique; repeated: {dup[:5]}")
    index = {c: k for k, c in enumerate(names)}
    for item, stem in zip(images, stems):
        w, h = item.size_wh_px
        _place(item.image_path, out / "images" / split / f"{stem}{item.image_path.suffix}")
        rows = []
        for c, (x1, y1, x2, y2) in zip(item.classes, item.boxes_px):
            rows.append(f"{index[c]} {(x1 + x2) / 2 / w:.7f} {(y1 + y2) / 2 / h:.7f} {(x2 - x1) / w:.7f} "
                        f"{(y2 - y1) / h:.7f}")
        lbl = out / "labels" / split / f"{stem}.txt"
        lbl.parent.mkdir(parents=True, exist_ok=True)
        lbl.write_text("".join(r + "\n" for r in rows))
    yaml_path = out / "data.yaml"
    yaml_path.write_text(f"# written by uavfuse; one split: point val at another folder for a held-out set\n"
                         f"path: {json.dumps(str(out))}\ntrain: images/{split}\nval: images/{split}\n"
                         f"nc: {len(names)}\nnames: {json.dumps(list(names))}\n")
    return yaml_path


def write_coco(images: Sequence[LabelledImage], json_path: str | Path,
               names: Sequence[str] = DETECTOR_CLASSES) -> Path:
    """Write a COCO detection JSON; ``file_name`` is relative to the JSON's folder, category ids 1..C."""
    path = Path(json_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cat_id = {c: k + 1 for k, c in enumerate(names)}
    doc = {"images": [], "annotations": [],
           "categories": [{"id": cat_id[c], "name": c, "supercategory": "target"} for c in names]}
    for iid, item in enumerate(images, 1):
        doc["images"].append({"id": iid, "file_name": os.path.relpath(item.image_path, path.parent),
                              "width": int(item.size_wh_px[0]), "height": int(item.size_wh_px[1])})
        for c, (x1, y1, x2, y2) in zip(item.classes, item.boxes_px):
            bw, bh = float(x2 - x1), float(y2 - y1)
            doc["annotations"].append({"id": len(doc["annotations"]) + 1, "image_id": iid,
                                       "category_id": cat_id[c], "bbox": [float(x1), float(y1), bw, bh],
                                       "area": bw * bh, "iscrowd": 0})
    path.write_text(json.dumps(doc))
    return path
