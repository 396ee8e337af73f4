"""camera evaluate: labels parsing, ground-truth identities, and the scores of a known video (real OpenCV file)."""

from __future__ import annotations

import argparse
import json
import sys

import cv2
import numpy as np
import pytest

from common import exitcodes
from services.camera import agent as camera_agent
from services.camera.detector import Detections
from services.camera.evaluate import (
    LabelsFormatError,
    evaluate_video,
    link_identities,
    load_video_labels,
)
from services.camera.evaluate import run as run_evaluate
from tests.conftest import SITES

pytest.importorskip("motmetrics")

N_FRAMES, W, H = 20, 160, 128


def _labels_doc(boxes, other=None, cls="drone"):
    return {"video": "T", "width": W, "height": H, "fps": 10.0, "frames": len(boxes), "class": cls,
            "boxes": boxes, **({"other_boxes": other} if other else {})}


def test_labels_read_every_stream_with_the_detector_class_names(tmp_path):
    p = tmp_path / "v.json"
    p.write_text(json.dumps(_labels_doc([[0, 1, 2, 11, 12], None, [2, 1, 2, 11, 12, 50, 50, 60, 70]],
                                        other={"bird": [None, [1, 5, 5, 9, 9], None]})))
    lab = load_video_labels(p)
    assert [len(b) for b in lab.boxes_px] == [1, 1, 2]
    assert lab.classes == [("quadrotor",), ("bird",), ("quadrotor", "quadrotor")]
    assert lab.fps == 10.0 and lab.size_wh_px == (W, H)
    assert lab.ids[1][0] != lab.ids[0][0]  # the bird is another identity than the drone


@pytest.mark.parametrize("entry, message", [
    ([1, 1, 2, 11, 12], "boxes[0]"),          # frame index does not match
    ([0, 1, 2, 11], "boxes[0]"),              # not 1 + 4k numbers
    ([0, 11, 2, 1, 12], "empty"),             # x2 < x1
])
def test_bad_label_entries_name_their_place(tmp_path, entry, message):
    p = tmp_path / "v.json"
    p.write_text(json.dumps(_labels_doc([entry])))
    with pytest.raises(LabelsFormatError, match=message.replace("[", r"\[")):
        load_video_labels(p)


def test_identities_follow_two_targets_through_a_gap():
    a = [np.array([[0, 0, 10, 10], [100, 0, 110, 10]]), np.zeros((0, 4)),
         np.array([[104, 2, 114, 12], [3, 1, 13, 11]]), np.array([[6, 1, 16, 11]])]
    ids = link_identities(a)
    assert list(ids[0]) == [0, 1] and list(ids[2]) == [1, 0] and list(ids[3]) == [0]
    assert [list(i) for i in link_identities([np.array([[0, 0, 5, 5]]), np.zeros((0, 4)),
                                              np.array([[90, 90, 95, 95]])])] == [[0], [], [0]]


class DarkBlobDetector:
    """A real detector on the pixels: dark blobs on a bright sky (score 0.9), plus one weak false box (0.1)."""

    classes = ("helicopter", "quadrotor", "bird")
    score_threshold = 0.25
    model_path = "blob"

    def detect(self, bgr, score_threshold=None):
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        n, _, stats, _ = cv2.connectedComponentsWithStats((grey < 100).astype(np.uint8))
        boxes = [[x, y, x + w, y + h] for x, y, w, h, _a in stats[1:]] + [[130, 100, 150, 120]]
        scores = [0.9] * (n - 1) + [0.1]
        keep = np.asarray(scores) > (self.score_threshold if score_threshold is None else score_threshold)
        b, s = np.asarray(boxes, float)[keep], np.asarray(scores)[keep]
        probs = np.tile([0.1, 0.8, 0.1], (len(b), 1))
        return Detections(b, s, probs, probs.argmax(1))


@pytest.fixture()
def labelled_video(tmp_path):
    """A 20-frame video of one dark square crossing the sky, and its labels."""
    path = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
    boxes = []
    for k in range(N_FRAMES):
        img = np.full((H, W, 3), 220, np.uint8)
        x = 10 + 5 * k
        img[40:60, x:x + 20] = 30
        vw.write(img)
        boxes.append([k, x, 40, x + 20, 60])
    vw.release()
    (tmp_path / "clip.json").write_text(json.dumps(_labels_doc(boxes)))
    return path


def test_a_detector_that_finds_the_target_scores_as_it_should(labelled_video):
    r = evaluate_video(labelled_video, load_video_labels(labelled_video.with_suffix(".json")), DarkBlobDetector())
    assert r["frames"] == N_FRAMES and r["gt_boxes"] == N_FRAMES
    assert r["ap50"] == 1.0 and r["recall"] == 1.0 and r["classification_accuracy"] == 1.0
    assert r["unmatched_per_frame"] == 0.0  # the weak box feeds the AP curve only, never the agent
    # DeepSORT confirms a track on its 3rd hit: 2 misses, then one identity to the end
    assert r["track_misses"] == 2 and r["id_switches"] == 0 and r["id_switches_per_min"] == 0.0
    assert r["mota"] == pytest.approx(1 - 2 / N_FRAMES) and r["idf1"] == pytest.approx(2 * 18 / (20 + 18), abs=1e-4)
    short = evaluate_video(labelled_video, load_video_labels(labelled_video.with_suffix(".json")), DarkBlobDetector(),
                           max_frames=5)
    assert short["frames"] == 5


def test_a_quadrotor_labelled_as_a_bird_is_a_classification_error(labelled_video, tmp_path):
    doc = json.loads(labelled_video.with_suffix(".json").read_text())
    (tmp_path / "bird.json").write_text(json.dumps({**doc, "class": "bird"}))
    r = evaluate_video(labelled_video, load_video_labels(tmp_path / "bird.json"), DarkBlobDetector())
    assert r["recall"] == 1.0 and r["classification_accuracy"] == 0.0


def test_missing_motmetrics_is_a_clear_error(labelled_video, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "motmetrics", None)  # import motmetrics -> ImportError
    args = argparse.Namespace(source=str(labelled_video), labels=None, model=str(labelled_video), json=None,
                              frames=None, threads=1, agnostic_nms=0.45, log_level="info")
    assert run_evaluate(args) == exitcodes.FAILURE
    assert "motmetrics is not installed" in capsys.readouterr().err


def test_camera_unpaced_needs_a_file_source():
    p = argparse.ArgumentParser()
    camera_agent.add_arguments(p)
    args = p.parse_args(["--site", str(SITES / "demo.toml"), "--camera", "west-cam1", "--unpaced"])
    assert args.unpaced and camera_agent.run(args) == exitcodes.BAD_CONFIG


def test_centre_hit_tracking_distance_matches_only_centres_inside_the_label_box():
    from services.camera.evaluate import _centre_distance

    gt = np.array([[0.0, 0.0, 40.0, 40.0], [100.0, 100.0, 110.0, 110.0]])
    det = np.array([[15.0, 15.0, 25.0, 25.0],  # tight box on the first label: IoU 0.06, centre inside
                    [102.0, 90.0, 108.0, 98.0]])  # above the second label: centre outside
    d = _centre_distance(gt, det)
    assert d.shape == (2, 2)
    assert d[0, 0] == 0.0 and np.isnan(d[0, 1]) and np.isnan(d[1, 0]) and np.isnan(d[1, 1])
