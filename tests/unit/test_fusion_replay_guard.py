"""Duplicates and replays refused by the fusion engine (services.fusion.replay_guard)."""

import numpy as np
import pytest

from common.config import load_site
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from services.fusion.engine import Rejected, build_engine
from services.fusion.replay_guard import ReplayGuard
from tests.conftest import SITES

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def demo():
    return load_site(SITES / "demo.toml")


def test_guard_is_per_sensor_and_bounded():
    g = ReplayGuard(depth=4)
    assert not g.is_duplicate("a", 10, 0) and g.is_duplicate("a", 10, 0)
    assert not g.is_duplicate("b", 10, 0)  # another sensor's same pair is its own message
    assert not g.is_duplicate("a", 10, 1) and not g.is_duplicate("a", 11, 0)  # seq or stamp differ: new
    for k in range(100):
        g.is_duplicate("a", 1000 + k, k)
    assert g.remembered() == 4 + 1 and g.duplicates == {"a": 1}
    assert g.is_duplicate("a", 1099, 99) and not g.is_duplicate("a", 10, 0)  # forgotten past the depth


def test_same_camera_and_radar_message_twice_is_refused_and_fused_once(demo):
    eng = build_engine(demo)
    synth = DetectionSynth(demo, np.random.default_rng(3))
    tgt = [SyntheticTarget(1, "quadrotor", np.array([60.0, 40.0, 40.0]), np.zeros(3))]
    cam = synth.camera("west-cam1", T0, tgt)
    rad = synth.radar("west-radar", T0, tgt)
    assert eng.admit_camera(cam, T0 + 10**7) and eng.admit_radar(rad, T0 + 10**7)
    for admit, msg in ((eng.admit_camera, cam), (eng.admit_radar, rad), (eng.admit_camera, cam)):
        with pytest.raises(Rejected) as e:
            admit(msg, T0 + 2 * 10**7)
        assert e.value.reason == "duplicate"
    assert eng.replays.duplicates == {"west-cam1": 2, "west-radar": 1}
    assert sum(eng.aligner.accepted.values()) == 2 and eng.seq_gaps == {}
    restarted = cam.model_copy(update={"seq": 0, "stamp_ns": T0 + 10**8})  # an agent restarted: seq from 0 again
    assert cam.seq == 0 and eng.admit_camera(restarted, T0 + 10**8 + 10**7)


def test_a_message_refused_for_its_stamp_is_not_remembered(demo):
    eng = build_engine(demo)
    cam = DetectionSynth(demo, np.random.default_rng(4)).camera("west-cam1", T0, [])
    with pytest.raises(Rejected, match="future_stamp"):
        eng.admit_camera(cam, T0 - 10 * 10**9)
    assert eng.admit_camera(cam, T0 + 10**7)
