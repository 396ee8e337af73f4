"""``uavfuse sim render --labels yolo|coco``: the rendered frames' labels, read back by the dataset readers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.cli import main
from services.detector.formats import read_dataset

ROOT = Path(__file__).resolve().parents[2]


def _scenario(tmp_path: Path) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(f"""
[scenario]
name = "labels"
site = "{ROOT / 'deploy/sites/paper.toml'}"
duration_s = 0.5
seed = 3
camera_fps = 4.0
radar_dwell_rate_hz = 2.0
[[targets]]
class = "quadrotor"
trajectory = {{ type = "hover", center_enu_m = [0.3, 3.5, 2.0] }}
[[targets]]
class = "bird"
trajectory = {{ type = "hover", center_enu_m = [-0.4, 4.0, 2.2] }}
""")
    return p


@pytest.mark.parametrize("kind", ["yolo", "coco"])
def test_render_writes_labels_that_read_back_as_the_renderers_boxes(tmp_path, kind):
    out = tmp_path / "out"
    code = main(["sim", "render", str(_scenario(tmp_path)), "--out", str(out), "--no-radar", "--no-progress",
                 "--labels", kind])
    assert code == 0
    truth = [json.loads(line) for line in (out / "camera" / "cam0" / "labels.jsonl").read_text().splitlines()]
    assert len(truth) == 2 and all(len(r["labels"]) == 2 for r in truth)
    ds = read_dataset(out / "yolo" if kind == "yolo" else out / "coco.json")
    assert ds.kind == kind and len(ds.images) == 2
    for rec, item in zip(truth, sorted(ds.images, key=lambda i: i.image_path.name)):
        assert item.size_wh_px == (1920, 1080)
        assert item.classes == tuple(lab["cls"] for lab in rec["labels"])
        np.testing.assert_allclose(item.boxes_px, [lab["bbox_px"] for lab in rec["labels"]], atol=1e-3)
