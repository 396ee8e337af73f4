"""DeepSORT tracker: life cycle in seconds, and identities on simulated sequences (motmetrics)."""

import numpy as np
import pytest

from common.config import load_site
from common.sensors import build_cameras
from services.camera.deepsort import Detection, Tracker, TrackerParams
from services.camera.tracking_eval import run_deepsort, score
from services.camera.tracking_sequences import crossing_bounce, crossing_pass, multi_target
from tests.conftest import SITES


@pytest.fixture(scope="module")
def camera():
    return build_cameras(load_site(SITES / "demo.toml"))["west-cam1"]


def _det(x, y, feature=None):
    return Detection([x - 8, y - 5, x + 8, y + 5], 0.9, [0.1, 0.8, 0.1], feature)


def test_tentative_until_n_init_hits_then_confirmed():
    tr = Tracker(TrackerParams(n_init=3))
    ids = [tr.step([_det(100 + 5 * k, 200)], 0.1 * k)[0] for k in range(5)]
    assert ids[:2] == [None, None]
    assert ids[2] is not None and ids[2] == ids[3] == ids[4]


def test_tentative_track_dies_on_its_first_miss():
    tr = Tracker(TrackerParams(n_init=3))
    tr.step([_det(100, 200)], 0.0)
    tr.step([], 0.1)
    assert tr.tracks == []


def test_deletion_after_max_age_in_seconds_not_frames():
    def run(dt_s):
        tr = Tracker(TrackerParams(n_init=1, max_age_s=1.0))
        tr.step([_det(300, 300)], 0.0)
        for k in range(1, 6):  # five empty frames
            tr.step([], k * dt_s)
        return len(tr.tracks)
    assert run(0.1) == 1   # 0.5 s without a detection: kept
    assert run(0.3) == 0   # 1.5 s: deleted, with the same number of frames


def test_lost_track_is_recovered_with_the_same_id_after_a_gap():
    tr = Tracker(TrackerParams(n_init=2, max_age_s=2.0))
    f = np.zeros(8, np.float32)
    f[2] = 1.0
    for k in range(5):
        tid = tr.step([_det(100 + 10 * k, 100, f)], 0.1 * k)[0]
    for k in range(5, 10):
        tr.step([], 0.1 * k)
    back = tr.step([_det(200, 100, f)], 1.0)[0]
    assert back == tid


def test_two_confirmed_tracks_on_one_target_become_the_older_one():
    """A second track on the same moving target (a coasting track that took its detection) is merged into
    the first, which takes the detection; the id published stays the older one."""
    import copy

    def run(duplicate_iou):
        tr = Tracker(TrackerParams(n_init=1, duplicate_iou=duplicate_iou))
        for k in range(3):
            first = tr.step([_det(100 + 20 * k, 200)], 0.1 * k)[0]
        twin = copy.deepcopy(tr.tracks[0])  # the same state under a younger id: one object, two tracks
        twin.track_id = 99
        tr.tracks.append(twin)
        return first, tr.step([_det(160, 200)], 0.3), [t.track_id for t in tr.tracks]

    first, ids, left = run(0.5)
    assert ids == [first] and left == [first]
    assert len(run(0.0)[2]) == 2  # without the merge both live on


def test_targets_crossing_head_on_keep_both_tracks_through_the_overlap():
    tr = Tracker(TrackerParams(n_init=1))
    ids = []
    for k in range(11):  # 10 px boxes meeting at x = 200 at k = 5, 40 px per frame each way
        ids.append(tr.step([_det(0 + 40 * k, 200), _det(400 - 40 * k, 200.5)], 0.1 * k))
    assert all(f == ids[1] for f in ids[1:]) and None not in ids[1]  # (a new track's first box has no id)


def _ids_ok(result):
    return result["num_switches"] == 0


def test_crossing_behind_pillar_appearance_keeps_ids_motion_alone_swaps(camera):
    """The case the paper uses DeepSORT for: targets meet hidden, turn back, re-emerge."""
    for seed in (1, 2):
        seq = crossing_bounce(camera, np.random.default_rng(seed))
        deep = score(seq, run_deepsort(seq, TrackerParams())[0])
        motion = score(seq, run_deepsort(seq, TrackerParams(use_appearance=False))[0])
        assert deep["num_switches"] == 0 and deep["idf1"] >= 0.9, deep
        assert motion["num_switches"] >= 1 and motion["idf1"] < 0.75, motion
        assert deep["mota"] >= 0.85


def test_open_sky_crossing_keeps_ids(camera):
    seq = crossing_pass(camera, np.random.default_rng(4))
    r = score(seq, run_deepsort(seq)[0])
    assert r["num_switches"] == 0 and r["idf1"] >= 0.9 and r["mota"] >= 0.85, r


def test_many_manoeuvring_targets_with_misses_and_false_alarms(camera):
    """Six targets, 8 % misses, 0.3 false alarms per frame, dropped frames (three seeds)."""
    results = []
    for seed in (10, 11, 12):
        seq = multi_target(camera, np.random.default_rng(seed))
        results.append(score(seq, run_deepsort(seq)[0]))
    assert np.mean([r["idf1"] for r in results]) >= 0.85, results
    assert min(r["mota"] for r in results) >= 0.8, results
    assert sum(r["num_switches"] for r in results) <= 6, results
