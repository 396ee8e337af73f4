"""Dataset formats: YOLO and COCO readers and writers (round trips), the training cache, typed errors."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from services.detector.format_writers import write_coco, write_yolo
from services.detector.formats import (
    DatasetFormatError,
    LabelledImage,
    UnknownClassError,
    import_dataset,
    map_class_names,
    read_coco,
    read_dataset,
    read_yolo,
    write_cache,
)
from services.detector.mini_yaml import parse_yaml_subset

CLASSES4 = ("helicopter", "quadrotor", "bird", "airplane")


def _images(tmp_path, sizes_wh, rng, per_image=3):
    """Images of the given sizes on disk, each with random boxes inside it."""
    out = []
    for k, (w, h) in enumerate(sizes_wh):
        p = tmp_path / "src" / f"img{k:03d}.png"
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
        x1 = rng.uniform(0, w - 20, per_image)
        y1 = rng.uniform(0, h - 20, per_image)
        x2 = x1 + rng.uniform(2, 19, per_image)
        y2 = y1 + rng.uniform(2, 19, per_image)
        cls = tuple(CLASSES4[i] for i in rng.integers(0, 4, per_image))
        out.append(LabelledImage(p, (w, h), np.column_stack([x1, y1, x2, y2]), cls))
    return out


def _same(a, b, tol_px):
    assert [i.size_wh_px for i in a] == [i.size_wh_px for i in b]
    for x, y in zip(a, b):
        assert x.classes == y.classes
        np.testing.assert_allclose(x.boxes_px, y.boxes_px, atol=tol_px)


def test_yolo_round_trip_gives_the_same_boxes(tmp_path):
    imgs = _images(tmp_path, [(64, 48), (80, 60), (64, 48)], np.random.default_rng(0))
    yaml_path = write_yolo(imgs, tmp_path / "yolo", names=CLASSES4)
    back = read_yolo(yaml_path, "train")
    _same(imgs, back.images, tol_px=1e-4)
    assert back.counts["images"] == 3 and back.counts["boxes"] == 9
    assert read_dataset(tmp_path / "yolo").counts == back.counts  # the folder form and the val split too
    assert len(read_yolo(yaml_path, "val").images) == 3


def test_coco_round_trip_gives_the_same_boxes(tmp_path):
    imgs = _images(tmp_path, [(64, 48), (100, 30)], np.random.default_rng(1))
    p = write_coco(imgs, tmp_path / "ann" / "coco.json", names=CLASSES4)
    back = read_dataset(p)
    assert back.kind == "coco"
    _same(imgs, back.images, tol_px=1e-9)


def test_class_names_map_case_insensitively_with_aliases_and_list_every_unknown():
    assert map_class_names(["Drone", "UAV", "quadcopter", "BIRD", "Airplane"]) == [
        "quadrotor", "quadrotor", "quadrotor", "bird", "airplane"]
    with pytest.raises(UnknownClassError) as err:
        map_class_names(["bird", "person", "car"])
    assert err.value.names == ["person", "car"] and "person" in str(err.value)
    assert map_class_names(["person", "Kite"], {"person": None, "kite": "bird"}) == [None, "bird"]
    with pytest.raises(DatasetFormatError):
        map_class_names(["x"], {"x": "tank"})


def _yolo_dir(tmp_path, rows, names="[drone, bird]", size=(100, 50)):
    root = tmp_path / "ds"
    (root / "images" / "train").mkdir(parents=True)
    (root / "labels" / "train").mkdir(parents=True)
    cv2.imwrite(str(root / "images" / "train" / "a.jpg"), np.zeros((size[1], size[0], 3), np.uint8))
    cv2.imwrite(str(root / "images" / "train" / "b.jpg"), np.zeros((size[1], size[0], 3), np.uint8))
    (root / "labels" / "train" / "a.txt").write_text(rows)
    (root / "data.yaml").write_text(f"path: .  # root\ntrain: images/train\nval: images/train\nnames: {names}\n")
    return root


def test_yolo_reader_scales_rows_to_pixels_and_counts_background_images(tmp_path):
    root = _yolo_dir(tmp_path, "0 0.5 0.5 0.2 0.4\n\n1 0 0 0.1 0.1 0.2 0.2 0.15 0.3\n")
    ds = read_yolo(root / "data.yaml")
    a, b = ds.images
    assert a.classes == ("quadrotor", "bird") and b.classes == ()
    np.testing.assert_allclose(a.boxes_px, [[40, 15, 60, 35], [0, 0, 20, 15]])  # the polygon's bounding box
    assert ds.counts["background_images"] == 1 and ds.counts["no_label_file"] == 1


@pytest.mark.parametrize("rows, message", [
    ("0 0.5 0.5 0.2\n", "line 1"),                       # too few values
    ("0 0.5 0.5 0.2 0.4\n0 0.5 x 0.2 0.4\n", "line 2"),  # not a number
    ("0 0.5 0.5 nan 0.4\n", "non-finite"),
    ("0 0.95 0.5 0.2 0.4\n", "outside"),                 # overhangs the right edge by 5 px
    ("2 0.5 0.5 0.2 0.4\n", "class index"),
    ("0 0.5 0.5 0 0.4\n", "empty box"),
])
def test_yolo_reader_refuses_bad_rows_naming_file_and_line(tmp_path, rows, message):
    root = _yolo_dir(tmp_path, rows)
    with pytest.raises(DatasetFormatError) as err:
        read_yolo(root / "data.yaml")
    assert message in str(err.value) and "a.txt" in str(err.value)
    assert isinstance(err.value, ValueError)


def test_yolo_reader_refuses_unknown_names_and_missing_sources(tmp_path):
    root = _yolo_dir(tmp_path, "0 0.5 0.5 0.2 0.4\n", names="{0: drone, 1: person, 2: car}")
    with pytest.raises(UnknownClassError) as err:
        read_yolo(root / "data.yaml")
    assert err.value.names == ["person", "car"]
    ds = read_yolo(root / "data.yaml", mapping={"person": None, "car": None})
    assert ds.counts["boxes"] == 1
    with pytest.raises(DatasetFormatError, match="no 'test' entry"):
        read_yolo(root / "data.yaml", "test", mapping={"person": None, "car": None})
    with pytest.raises(DatasetFormatError, match="does not exist"):
        read_yolo(tmp_path / "nowhere.yaml")


def _coco(tmp_path, annotations, images=None):
    cv2.imwrite(str(tmp_path / "x.png"), np.zeros((40, 60, 3), np.uint8))
    doc = {"images": images or [{"id": 7, "file_name": "x.png", "width": 60, "height": 40}],
           "annotations": annotations, "categories": [{"id": 3, "name": "UAV"}, {"id": 4, "name": "helicopter"}]}
    p = tmp_path / "c.json"
    p.write_text(json.dumps(doc))
    return p


def test_coco_reader_reads_pixels_and_counts_crowd_regions(tmp_path):
    p = _coco(tmp_path, [{"id": 1, "image_id": 7, "category_id": 3, "bbox": [10, 5, 20, 10]},
                         {"id": 2, "image_id": 7, "category_id": 4, "bbox": [0, 0, 60, 40], "iscrowd": 1}])
    ds = read_coco(p)
    assert ds.images[0].classes == ("quadrotor",) and ds.counts["crowd_dropped"] == 1
    np.testing.assert_allclose(ds.images[0].boxes_px, [[10, 5, 30, 15]])


@pytest.mark.parametrize("ann, images, message", [
    ({"id": 1, "image_id": 7, "category_id": 3, "bbox": [50, 5, 20, 10]}, None, "annotations[0]"),  # outside
    ({"id": 1, "image_id": 7, "category_id": 3, "bbox": [1, 2, 3]}, None, "4 numbers"),
    ({"id": 1, "image_id": 8, "category_id": 3, "bbox": [1, 2, 3, 4]}, None, "image_id"),
    ({"id": 1, "image_id": 7, "category_id": 3, "bbox": [1, 2, 3, 4]},
     [{"id": 7, "file_name": "missing.png", "width": 60, "height": 40}], "does not exist"),
])
def test_coco_reader_refuses_bad_elements_naming_them(tmp_path, ann, images, message):
    p = _coco(tmp_path, [ann], images)
    with pytest.raises(DatasetFormatError) as err:
        read_coco(p)
    assert message in str(err.value) and "c.json" in str(err.value)


def test_coco_reader_names_the_line_of_broken_json(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"images": [],\n "annotations": [,]}')
    with pytest.raises(DatasetFormatError, match="line 2"):
        read_coco(p)


def test_cache_pads_top_left_downscales_what_does_not_fit_and_scales_its_boxes(tmp_path):
    rng = np.random.default_rng(2)
    imgs = _images(tmp_path, [(64, 48), (64, 48), (32, 24), (128, 48)], rng)
    meta = write_cache(read_coco(write_coco(imgs, tmp_path / "c.json", CLASSES4)), tmp_path / "cache")
    assert meta["source_size"] == [64, 48] and meta["frames"] == 4 and meta["scale"] == 1.0
    assert meta["kind"] == "coco" and meta["counts"]["downscaled"] == 1 and meta["counts"]["padded"] == 2
    frames = np.load(tmp_path / "cache" / "frames.npy", mmap_mode="r")
    recs = json.loads((tmp_path / "cache" / "labels.json").read_text())
    assert frames.shape == (4, 48, 64, 3) and frames.dtype == np.uint8 and len(recs) == 4
    small = cv2.imread(str(imgs[2].image_path))
    assert np.array_equal(frames[2, :24, :32], small) and np.all(frames[2, 24:] == 114) and np.all(frames[2, :, 32:] == 114)
    assert np.all(frames[3, 24:] == 114)  # 128x48 halves to 64x24, top-left
    np.testing.assert_allclose([lab["bbox_px"] for lab in recs[3]["labels"]], imgs[3].boxes_px * 0.5, atol=2e-3)
    np.testing.assert_allclose([lab["bbox_px"] for lab in recs[0]["labels"]], imgs[0].boxes_px, atol=2e-3)
    assert recs[0]["light"] == "day" and recs[0]["source"] == str(imgs[0].image_path)
    again = import_dataset(tmp_path / "c.json", tmp_path / "cache2", size_wh_px=(128, 48))  # nothing downscaled
    assert json.loads((again / "meta.json").read_text())["counts"].get("downscaled", 0) == 0
    assert {lab["cls"] for r in recs for lab in r["labels"]} <= set(CLASSES4)
    assert all(lab["detectable"] is True for r in recs for lab in r["labels"])


def test_yaml_subset_parser_reads_dataset_files_and_names_bad_lines():
    text = ("# comment\npath: ../datasets/x  # root\ntrain: [images/a, 'images/b c']\nval: images/val\n"
            "names:\n  0: drone\n  1: 'bird # not a comment'\nnc: 2\nextra:\n  - 1.5\n  - null\n"
            "multi: [a,\n  b]\n")
    d = parse_yaml_subset(text)
    assert d == {"path": "../datasets/x", "train": ["images/a", "images/b c"], "val": "images/val",
                 "names": {0: "drone", 1: "bird # not a comment"}, "nc": 2, "extra": [1.5, None],
                 "multi": ["a", "b"]}
    with pytest.raises(DatasetFormatError, match="line 2"):
        parse_yaml_subset("a: 1\n  b: 2\n")
    assert math.isclose(parse_yaml_subset("x: 1e-3\n")["x"], 1e-3)
