"""Detector datasets: the sequential (version 1) and chunked (version 2) renderings."""

import json

import numpy as np
import pytest

from simulators.frame_dataset import build_dataset, load_labels


def _read(d):
    meta, recs = load_labels(d)
    return meta, recs, np.load(d / "frames.npy")


def test_chunked_rendering_does_not_depend_on_the_worker_count(tmp_path):
    a = build_dataset(tmp_path / "a", 12, 5, frames_per_camera=4, chunk_frames=8, workers=1)
    b = build_dataset(tmp_path / "b", 12, 5, frames_per_camera=4, chunk_frames=8, workers=2)
    ma, ra, fa = _read(a)
    mb, rb, fb = _read(b)
    assert fa.shape == (12, 360, 640, 3) and np.array_equal(fa, fb) and ra == rb
    assert ma == mb and ma["version"] == 2 and ma["chunk_frames"] == 8
    assert not (a / "frames.npy.tmp").exists()
    assert not np.array_equal(fa[:4], fa[8:])  # each chunk has its own seed, not a copy of chunk 0
    # chunk 1 (frames 8-11) is its own random stream: not frames 8-11 of one sequential stream
    s = build_dataset(tmp_path / "s", 12, 5, frames_per_camera=4)
    ms, _, fs = _read(s)
    assert ms["version"] == 1 and "chunk_frames" not in ms
    assert not np.array_equal(fs[8:], fa[8:])


def test_sequential_rendering_is_reproducible(tmp_path):
    a = build_dataset(tmp_path / "a", 4, 9, frames_per_camera=4)
    b = build_dataset(tmp_path / "b", 4, 9, frames_per_camera=4)
    assert np.array_equal(_read(a)[2], _read(b)[2]) and json.loads((a / "labels.json").read_text()) == _read(b)[1]


def test_chunks_must_hold_whole_cameras(tmp_path):
    with pytest.raises(ValueError, match="multiple of frames_per_camera"):
        build_dataset(tmp_path / "x", 8, 1, frames_per_camera=4, chunk_frames=6)
    assert not (tmp_path / "x").exists()  # refused before anything is written
