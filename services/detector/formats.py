"""Detector datasets in the formats people use: YOLO folders and COCO JSON, in and out.

Readers give :class:`LabelledImage` items (boxes in the image's pixels, detector class names);
:func:`write_cache` stores them in the training-cache layout ``uavfuse detector train/evaluate``
read; :mod:`services.detector.format_writers` goes the other way (``sim render --labels``).

* YOLO (Ultralytics layout): ``data.yaml`` with ``path`` (dataset root, relative to the yaml's
  folder; default that folder), ``train`` / ``val`` / ``test`` (a folder of images, a ``.txt``
  list of image paths, or a list of those) and ``names`` (list, or dict of index -> name).
  Labels sit at the image's path with its last ``images`` component replaced by ``labels``
  and the suffix by ``.txt``: one ``cls cx cy w h`` row per box, normalised to 0-1 (a polygon
  row ``cls x1 y1 x2 y2 ...`` is read as its bounding box); no label file: a background image.
* COCO: ``images`` (``id``, ``file_name``, ``width``, ``height``), ``annotations``
  (``image_id``, ``category_id``, ``bbox`` = [x, y, w, h] pixels, optional ``iscrowd``; crowd
  regions are counted and left out) and ``categories`` (``id``, ``name``).

Boxes are edge-style continuous pixels (pixel j spans [j, j + 1]), the convention of YOLO's
normalised rows, of COCO and of the renderer, so no half-pixel shift is applied anywhere.
Class names map to :data:`DETECTOR_CLASSES` case-insensitively, with :data:`ALIASES`
(``drone`` / ``uav`` / ``quadcopter`` -> ``quadrotor``); any other name is an
:class:`UnknownClassError` listing every such name, unless ``mapping`` names it (mapping to
None drops its boxes, counted). Bad input (missing files, malformed rows, NaN, boxes outside
the image by more than :data:`EDGE_TOLERANCE_PX`) raises :class:`DatasetFormatError`, a
``ValueError`` naming the file and the line (or JSON element); nothing is skipped without a
count in :attr:`Dataset.counts`.

Cache layout (:func:`write_cache`): ``meta.json`` (version, kind, scale 1.0, source_size
[W, H], source, frames, counts), ``labels.json`` (one record per image: ``labels`` [{cls,
bbox_px, detectable}], ``light`` "day", ``source`` image path) and ``frames.npy`` ((N, H, W, 3)
uint8 BGR, written through a memory map). Images of another size are placed top-left on a
grey-114 canvas of the common size (``size_wh_px``, default the most frequent image size),
downscaled first (boxes with them) only when they do not fit.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from services.detector.classes import DETECTOR_CLASSES
from services.detector.mini_yaml import load_yaml

__all__ = [
    "ALIASES", "DETECTOR_CLASSES", "EDGE_TOLERANCE_PX", "Dataset", "DatasetFormatError", "LabelledImage",
    "UnknownClassError", "import_dataset", "map_class_names", "read_coco", "read_dataset", "read_yolo",
    "write_cache",
]

ALIASES = {"drone": "quadrotor", "uav": "quadrotor", "quadcopter": "quadrotor"}
EDGE_TOLERANCE_PX = 1.0  # a box may overhang the image by this much (rounding); it is clipped
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
PAD_VALUE = 114
CACHE_VERSION = 1


class DatasetFormatError(ValueError):
    """A dataset file that does not read as its format says.

    Attributes
    ----------
    path : the file at fault.
    where : ``"line N"`` in a text file, ``"annotations[i]"`` in a JSON file, or None.
    """

    def __init__(self, path: str | Path, where: str | None, message: str):
        self.path, self.where = Path(path), where
        super().__init__(f"{path}{f' ({where})' if where else ''}: {message}")


class UnknownClassError(DatasetFormatError):
    """Class names that map to no detector class (all of them in ``names``)."""

    def __init__(self, path: str | Path, names: Sequence[str], classes: Sequence[str]):
        self.names = list(names)
        super().__init__(path, None, f"unknown class names {self.names}: map each to one of {list(classes)} "
                                     "(or to None to drop its boxes)")


@dataclass(frozen=True)
class LabelledImage:
    """One image and its boxes.

    Attributes
    ----------
    image_path : the image file.
    size_wh_px : (width, height) of the image, pixels.
    boxes_px : (N, 4) float x1 y1 x2 y2, edge-style pixels of this image.
    classes : N detector class names.
    """

    image_path: Path
    size_wh_px: tuple[int, int]
    boxes_px: np.ndarray
    classes: tuple[str, ...]


@dataclass
class Dataset:
    """A dataset read from disk: its images, and counts of everything not kept as a box."""

    kind: str
    source: Path
    images: list[LabelledImage]
    counts: dict[str, int] = field(default_factory=dict)


def map_class_names(names: Sequence[str], mapping: dict[str, str | None] | None = None,
                    classes: Sequence[str] = DETECTOR_CLASSES, source: str | Path = "<names>") -> list[str | None]:
    """Dataset class names -> detector class names (None: dropped by ``mapping``).

    ``mapping`` keys are matched case-insensitively and win over the built-in names and
    :data:`ALIASES`. Raises :class:`UnknownClassError` listing every name that maps nowhere.
    """
    table = {c.lower(): c for c in classes}
    table.update({k: v for k, v in ALIASES.items() if v in classes})
    user = {str(k).strip().lower(): v for k, v in (mapping or {}).items()}
    bad_targets = sorted({str(v) for v in user.values() if v is not None and v not in classes})
    if bad_targets:
        raise DatasetFormatError(source, None, f"mapping targets {bad_targets} are not classes {list(classes)}")
    out: list[str | None] = []
    unknown = []
    for n in names:
        key = str(n).strip().lower()
        if key in user:
            out.append(user[key])
        elif key in table:
            out.append(table[key])
        else:
            unknown.append(str(n))
            out.append(None)
    if unknown:
        raise UnknownClassError(source, unknown, classes)
    return out


def _checked_box(x1: float, y1: float, x2: float, y2: float, size_wh_px, path, where) -> list[float]:
    """A finite, non-empty box inside the image (within the tolerance), clipped to it."""
    w, h = size_wh_px
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
        raise DatasetFormatError(path, where, "box has a non-finite value")
    if x2 <= x1 or y2 <= y1:
        raise DatasetFormatError(path, where, f"empty box [{x1:g}, {y1:g}, {x2:g}, {y2:g}]")
    t = EDGE_TOLERANCE_PX
    if x1 < -t or y1 < -t or x2 > w + t or y2 > h + t:
        raise DatasetFormatError(path, where, f"box [{x1:g}, {y1:g}, {x2:g}, {y2:g}] px lies outside the "
                                              f"{w}x{h} image")
    return [min(max(x1, 0.0), w), min(max(y1, 0.0), h), min(max(x2, 0.0), w), min(max(y2, 0.0), h)]


def _image_size_wh(path: Path) -> tuple[int, int]:
    if not path.is_file():
        raise DatasetFormatError(path, None, "image file does not exist")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetFormatError(path, None, "image cannot be decoded")
    return int(bgr.shape[1]), int(bgr.shape[0])


# -- YOLO ---------------------------------------------------------------------------
def _yolo_names(cfg: dict, path: Path) -> list[str]:
    names = cfg.get("names")
    if isinstance(names, dict):
        try:
            idx = {int(k): str(v) for k, v in names.items()}
        except (TypeError, ValueError):
            raise DatasetFormatError(path, None, "'names' keys must be class indices") from None
        if sorted(idx) != list(range(len(idx))):
            raise DatasetFormatError(path, None, f"'names' indices {sorted(idx)} are not 0..{len(idx) - 1}")
        return [idx[k] for k in range(len(idx))]
    if isinstance(names, list) and names:
        return [str(n) for n in names]
    raise DatasetFormatError(path, None, "'names' must be a non-empty list or an index -> name dict")


def _yolo_images(root: Path, spec, yaml_path: Path) -> list[Path]:
    out: list[Path] = []
    for s in spec if isinstance(spec, list) else [spec]:
        q = Path(str(s))
        q = q if q.is_absolute() else root / q
        if q.is_dir():
            out += sorted(p for p in q.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        elif q.is_file() and q.suffix == ".txt":
            for line in q.read_text().splitlines():
                if line.strip():
                    p = Path(line.strip())
                    out.append(p if p.is_absolute() else q.parent / p)
        else:
            raise DatasetFormatError(yaml_path, None, f"image source {q} does not exist")
    return out


def _yolo_label_path(image: Path) -> Path:
    parts = list(image.parts)
    if "images" in parts:
        k = len(parts) - 1 - parts[::-1].index("images")
        parts[k] = "labels"
    return Path(*parts).with_suffix(".txt")


def _yolo_rows(path: Path, size_wh_px, classes_of: list[str | None], counts: Counter):
    w, h = size_wh_px
    boxes, names = [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        where = f"line {n}"
        try:
            cls_f, *vals = (float(v) for v in parts)
        except ValueError:
            raise DatasetFormatError(path, where, f"not numbers: {line.strip()!r}") from None
        if len(vals) == 4:
            cx, cy, bw, bh = vals
            x1, y1, x2, y2 = cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2
        elif len(vals) >= 6 and len(vals) % 2 == 0:  # a segment polygon: its bounding box
            xs, ys = vals[0::2], vals[1::2]
            x1, y1, x2, y2 = min(xs), min(ys), max(xs), max(ys)
        else:
            raise DatasetFormatError(path, where, f"{len(parts)} values; expected 'cls cx cy w h'")
        if not math.isfinite(cls_f) or cls_f != int(cls_f) or not 0 <= cls_f < len(classes_of):
            raise DatasetFormatError(path, where, f"class index {parts[0]} is not in 0..{len(classes_of) - 1}")
        box = _checked_box(x1 * w, y1 * h, x2 * w, y2 * h, size_wh_px, path, where)
        name = classes_of[int(cls_f)]
        if name is None:
            counts["dropped_by_mapping"] += 1
            continue
        boxes.append(box)
        names.append(name)
    return np.asarray(boxes, float).reshape(-1, 4), tuple(names)


def read_yolo(data_yaml: str | Path, split: str = "train", mapping: dict[str, str | None] | None = None,
              classes: Sequence[str] = DETECTOR_CLASSES) -> Dataset:
    """Read one split of an Ultralytics YOLO dataset (``data_yaml``: the yaml, or the folder holding ``data.yaml``)."""
    yaml_path = Path(data_yaml)
    yaml_path = yaml_path / "data.yaml" if yaml_path.is_dir() else yaml_path
    if not yaml_path.is_file():
        raise DatasetFormatError(yaml_path, None, "dataset yaml does not exist")
    cfg = load_yaml(yaml_path)
    if not isinstance(cfg, dict):
        raise DatasetFormatError(yaml_path, None, "not a mapping of keys")
    classes_of = map_class_names(_yolo_names(cfg, yaml_path), mapping, classes, yaml_path)
    root = Path(str(cfg.get("path") or "."))
    root = root if root.is_absolute() else yaml_path.parent / root
    if cfg.get(split) is None:
        raise DatasetFormatError(yaml_path, None, f"no {split!r} entry")
    counts: Counter = Counter()
    items = []
    for img in _yolo_images(root, cfg[split], yaml_path):
        size = _image_size_wh(img)
        lbl = _yolo_label_path(img)
        boxes, names = (_yolo_rows(lbl, size, classes_of, counts) if lbl.is_file()
                        else (np.zeros((0, 4)), ()))
        counts["background_images"] += int(len(names) == 0)
        counts["no_label_file"] += int(not lbl.is_file())
        items.append(LabelledImage(img, size, boxes, names))
    if not items:
        raise DatasetFormatError(yaml_path, None, f"split {split!r} has no images")
    counts.update(images=len(items), boxes=sum(len(i.classes) for i in items))
    return Dataset("yolo", yaml_path, items, dict(counts))


# -- COCO ---------------------------------------------------------------------------
def _json_list(doc: dict, key: str, path: Path) -> list:
    v = doc.get(key)
    if not isinstance(v, list):
        raise DatasetFormatError(path, None, f"{key!r} must be a list")
    return v


def read_coco(json_path: str | Path, images_dir: str | Path | None = None,
              mapping: dict[str, str | None] | None = None, classes: Sequence[str] = DETECTOR_CLASSES) -> Dataset:
    """Read a COCO detection JSON; ``file_name`` is relative to ``images_dir`` (default the JSON's folder)."""
    path = Path(json_path)
    if not path.is_file():
        raise DatasetFormatError(path, None, "COCO JSON does not exist")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetFormatError(path, f"line {err.lineno}", f"not JSON: {err.msg}") from None
    if not isinstance(doc, dict):
        raise DatasetFormatError(path, None, "top level must be an object")
    base = Path(images_dir) if images_dir is not None else path.parent
    cats = {}
    for i, c in enumerate(_json_list(doc, "categories", path)):
        if not isinstance(c, dict) or "id" not in c or "name" not in c:
            raise DatasetFormatError(path, f"categories[{i}]", "needs 'id' and 'name'")
        cats[c["id"]] = str(c["name"])
    cls_of = dict(zip(cats, map_class_names(list(cats.values()), mapping, classes, path)))
    images: dict = {}
    for i, im in enumerate(_json_list(doc, "images", path)):
        where = f"images[{i}]"
        try:
            iid, fname, size = im["id"], str(im["file_name"]), (int(im["width"]), int(im["height"]))
        except (KeyError, TypeError, ValueError):
            raise DatasetFormatError(path, where, "needs 'id', 'file_name', 'width' and 'height'") from None
        if iid in images:
            raise DatasetFormatError(path, where, f"duplicate image id {iid}")
        if not (base / fname).is_file():
            raise DatasetFormatError(path, where, f"image {base / fname} does not exist (set images_dir?)")
        images[iid] = (base / fname, size, [], [])
    counts: Counter = Counter()
    for i, a in enumerate(_json_list(doc, "annotations", path)):
        where = f"annotations[{i}]"
        if not isinstance(a, dict) or a.get("image_id") not in images or a.get("category_id") not in cats:
            raise DatasetFormatError(path, where, "needs a known 'image_id' and 'category_id'")
        bb = a.get("bbox")
        if not isinstance(bb, list) or len(bb) != 4 or not all(isinstance(v, (int, float)) for v in bb):
            raise DatasetFormatError(path, where, f"bbox must be 4 numbers [x, y, w, h], got {bb!r}")
        img = images[a["image_id"]]
        box = _checked_box(bb[0], bb[1], bb[0] + bb[2], bb[1] + bb[3], img[1], path, where)
        if a.get("iscrowd", 0):
            counts["crowd_dropped"] += 1
        elif cls_of[a["category_id"]] is None:
            counts["dropped_by_mapping"] += 1
        else:
            img[2].append(box)
            img[3].append(cls_of[a["category_id"]])
    if not images:
        raise DatasetFormatError(path, None, "no images")
    items = [LabelledImage(p, size, np.asarray(b, float).reshape(-1, 4), tuple(c)) for p, size, b, c in images.values()]
    counts.update(images=len(items), boxes=sum(len(i.classes) for i in items),
                  background_images=sum(len(i.classes) == 0 for i in items))
    return Dataset("coco", path, items, dict(counts))


def read_dataset(source: str | Path, split: str = "train", **kw) -> Dataset:
    """:func:`read_coco` for a ``.json`` file (``split`` unused), else :func:`read_yolo` (a yaml, or its folder)."""
    p = Path(source)
    if p.suffix.lower() == ".json":
        return read_coco(p, **kw)
    return read_yolo(p, split, **kw)


# -- the training cache ---------------------------------------------------------------
def _common_size(images: Sequence[LabelledImage]) -> tuple[int, int]:
    """The most frequent image size; ties go to the larger area."""
    c = Counter(tuple(i.size_wh_px) for i in images)
    return max(c, key=lambda s: (c[s], s[0] * s[1]))


def write_cache(dataset: Dataset, out_dir: str | Path, size_wh_px: tuple[int, int] | None = None) -> dict:
    """Write ``dataset`` in the training-cache layout (module notes); returns the meta dict written."""
    if not dataset.images:
        raise ValueError("the dataset has no images")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    W, H = (int(v) for v in (size_wh_px or _common_size(dataset.images)))
    n = len(dataset.images)
    tmp = out / "frames.npy.tmp"
    arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(n, H, W, 3))
    records, counts = [], Counter(dataset.counts)
    for k, item in enumerate(dataset.images):
        bgr = cv2.imread(str(item.image_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetFormatError(item.image_path, None, "image cannot be read")
        h, w = bgr.shape[:2]
        if (w, h) != tuple(item.size_wh_px):
            raise DatasetFormatError(item.image_path, None, f"image is {w}x{h}, its labels say "
                                                            f"{item.size_wh_px[0]}x{item.size_wh_px[1]}")
        s = min(1.0, W / w, H / h)
        if s < 1.0:
            nw, nh = min(W, max(1, round(w * s))), min(H, max(1, round(h * s)))
            bgr = cv2.resize(bgr, (nw, nh), interpolation=cv2.INTER_AREA)
            counts["downscaled"] += 1
        nh, nw = bgr.shape[:2]
        counts["padded"] += int((nw, nh) != (W, H))
        arr[k] = PAD_VALUE
        arr[k, :nh, :nw] = bgr
        boxes_px = item.boxes_px * np.array([nw / w, nh / h, nw / w, nh / h])
        records.append({"labels": [{"cls": c, "bbox_px": [round(float(v), 3) for v in b], "detectable": True}
                                   for c, b in zip(item.classes, boxes_px)],
                        "light": "day", "source": str(item.image_path)})
    arr.flush()
    del arr
    tmp.replace(out / "frames.npy")
    (out / "labels.json").write_text(json.dumps(records))
    meta = {"version": CACHE_VERSION, "kind": dataset.kind, "scale": 1.0, "source_size": [W, H],
            "source": str(dataset.source), "frames": n, "counts": dict(counts)}
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    return meta


def import_dataset(source: str | Path, out_dir: str | Path, split: str = "train",
                   mapping: dict[str, str | None] | None = None, classes: Sequence[str] = DETECTOR_CLASSES,
                   size_wh_px: tuple[int, int] | None = None) -> Path:
    """:func:`read_dataset` then :func:`write_cache` into ``out_dir``; returns ``out_dir``.

    ``source``: a COCO ``.json``, a YOLO ``data.yaml`` or the folder holding it (``split`` of it).
    """
    write_cache(read_dataset(source, split, mapping=mapping, classes=classes), out_dir, size_wh_px)
    return Path(out_dir)
