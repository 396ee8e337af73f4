"""Thermal detector training mix: rendered thermal frames beside real ir videos, weighted by repeats."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from services.detector import cli
from services.detector.data import CropDataset
from services.detector.train import TrainConfig, dataset_dir


def _cache(d, n: int, value: int, h: int = 32, w: int = 40):
    """A training cache of ``n`` frames filled with ``value`` and one labelled box each."""
    d.mkdir(parents=True)
    np.save(d / "frames.npy", np.full((n, h, w, 3), value, np.uint8))
    recs = [{"labels": [{"cls": "quadrotor", "bbox_px": [10, 10, 20, 18], "detectable": True}]} for _ in range(n)]
    (d / "labels.json").write_text(json.dumps(recs))
    (d / "meta.json").write_text(json.dumps({"scale": 1.0}))
    return d


def test_repeats_draw_a_source_that_many_times_per_epoch(tmp_path):
    rendered, real = _cache(tmp_path / "r", 3, 200), _cache(tmp_path / "v", 5, 50)
    ds = CropDataset([rendered, real], crop_px=16, crops_per_frame=2, repeats=(2, 1), augment=False)
    assert len(ds) == 2 * (2 * 3 + 5)
    drawn = np.bincount(ds.order, minlength=8)
    assert drawn.tolist() == [2, 2, 2, 1, 1, 1, 1, 1]
    # every epoch slot maps to its frame: the rendered (bright) ones fill 6 of the 11 slots
    bright = [float(ds[i][0].mean()) > 0.5 for i in range(len(ds.order))]
    assert sum(bright) == 6
    assert len(CropDataset([rendered, real], crop_px=16)) == 2 * 8  # default: each frame once


def test_repeats_must_match_the_sources(tmp_path):
    a = _cache(tmp_path / "a", 2, 10)
    with pytest.raises(ValueError):
        CropDataset([a], crop_px=16, repeats=(1, 1))
    with pytest.raises(ValueError):
        CropDataset([a], crop_px=16, repeats=(0,))


def test_thermal_caches_are_named_apart_from_visible_ones():
    vis = TrainConfig(out_dir="r", train_frames=10)
    thm = TrainConfig(out_dir="r", train_frames=10, render_modality="thermal", render_scenery=True, data_scale=1.0)
    assert dataset_dir(vis, "train").name == "train_seed1_n10"  # as before the option
    assert dataset_dir(thm, "train").name == "train_thermal_scenery_s1_seed1_n10"
    assert dataset_dir(thm, "eval").name == "eval_thermal_scenery_seed1001_n600"


def test_cli_passes_the_render_options(monkeypatch):
    seen = {}

    def fake_train(cfg, resume=True):  # the loop itself is tested elsewhere; here only the wiring
        seen["cfg"] = cfg
        return "x.pt"

    monkeypatch.setattr("services.detector.train.train", fake_train)
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    args = p.parse_args(["train", "--frames", "8", "--render-modality", "thermal", "--render-scenery",
                         "--render-repeat", "3", "--data-scale", "1", "--no-eval"])
    assert cli.run(args) == 0
    cfg = seen["cfg"]
    assert (cfg.render_modality, cfg.render_scenery, cfg.render_repeat, cfg.data_scale) == ("thermal", True, 3, 1.0)
