"""The track's class belief over time (services.fusion.classification.ClassBelief)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from common.config import ClassificationSettings, FusionSettings
from common.messages import CLASSES
from services.fusion.classification import (
    ClassBelief,
    SensorFusion,
    bayes_class_step,
    load_weight_table,
)

ROOT = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000_000_000_000
DT_NS = 200_000_000  # one fusion window, 0.2 s
HELI, QUAD, BIRD = (np.eye(3)[i] for i in range(3))
NAN = np.nan
BAYES = ClassificationSettings()  # the shipped defaults
EMA = ClassificationSettings(belief="ema")


def _m(fused) -> np.ndarray:
    """A fused vector over CLASSES: three-class vectors leave airplane unscored (NaN)."""
    f = np.asarray(fused, float)
    return np.append(f, np.full(len(CLASSES) - len(f), NAN))


def _feed(b: ClassBelief, fused, n: int, t_ns: int) -> tuple[int, list[str]]:
    """n windows of the same fused vector, DT_NS apart; the next stamp and the labels after each."""
    labels = []
    for _ in range(n):
        b.update(_m(fused), t_ns)
        labels.append(b.label)
        t_ns += DT_NS
    return t_ns, labels


def test_settings_are_validated():
    assert FusionSettings().classification.belief == "bayes"
    assert FusionSettings.model_validate({"classification": {"belief": "ema"}}).classification.belief == "ema"
    for bad in ({"belief": "kalman"}, {"temper": 0.0}, {"temper": 1.5}, {"change_rate_hz": -1.0},
                {"score_floor": 0.0}, {"score_floor": 1.0}, {"colour": "red"}):
        with pytest.raises(ValidationError):
            ClassificationSettings.model_validate(bad)


def test_consistent_weak_evidence_converges_to_high_confidence():
    weak = [0.45, 0.30, 0.25]  # a quadrotor-ish window, never above 0.45
    bayes, ema = ClassBelief(BAYES), ClassBelief(EMA)
    for b in (bayes, ema):
        _feed(b, np.roll(weak, 1), 30, T0)  # 6 s of the same weak quadrotor lead
    assert bayes.label == "quadrotor" and bayes.confidence > 0.9
    assert ema.belief[1] == pytest.approx(0.45)  # the moving average never gets past the window's score
    assert ema.label == "unknown"  # ... nor, here, to min_confidence
    assert bayes.last_fused[1] == pytest.approx(0.45)  # the window's own output is kept as it was


def test_a_sustained_switch_of_evidence_changes_the_label_within_a_bounded_time():
    b = ClassBelief(BAYES)
    t, _ = _feed(b, [0.74, 0.13, 0.13], 50, T0)  # 10 s of helicopter: the belief saturates
    assert b.label == "helicopter" and b.confidence > 0.99
    switch_ns = t
    t, labels = _feed(b, [0.13, 0.74, 0.13], 30, t)  # then the evidence says quadrotor
    assert labels[0] == "helicopter"  # one window does not flip a settled label
    k = labels.index("quadrotor")
    # bound: the other class's floor after a window (module docstring) caps the helicopter's
    # log-odds; each window takes temper * ln(0.74 / 0.13) off them; then margin and sustain
    s = BAYES
    c = (1 - math.exp(-s.change_rate_hz * DT_NS * 1e-9)) / 3  # three classes known (no airplane scored)
    max_log_odds = math.log(1 / (s.score_floor ** s.temper * c))
    per_window = s.temper * math.log(0.74 / 0.13)
    bound_windows = math.ceil(max_log_odds / per_window) + 1 + math.ceil(0.4 / (DT_NS * 1e-9))
    assert 1 <= k <= bound_windows
    assert (k * DT_NS) * 1e-9 < 5.0, "a sustained switch must show within seconds"
    assert all(lb == "quadrotor" for lb in labels[k:])
    assert switch_ns + k * DT_NS <= t


def test_uninformative_windows_change_nothing():
    b = ClassBelief(BAYES)
    t, _ = _feed(b, [0.6, 0.3, 0.1], 5, T0)
    before, label = b.belief.copy(), b.label
    t2, labels = _feed(b, np.full(3, 1 / 3), 20, t)  # 4 s of the radar's "cannot classify"
    assert np.array_equal(b.belief, before) and set(labels) == {label}
    assert np.allclose(b.last_fused[:3], 1 / 3)  # the window's output is still reported as it was
    b.update(_m([0.2, 0.7, 0.1]), t2)
    # as if the flat windows had never come: the same window after the same gap of capture time
    ref = ClassBelief(BAYES)
    _feed(ref, [0.6, 0.3, 0.1], 5, T0)
    ref.update(_m([0.2, 0.7, 0.1]), t2)
    np.testing.assert_allclose(b.belief, ref.belief, rtol=1e-12)
    # all-zero windows (no class at all) are flat too, and so is a window scoring one class only
    z = ClassBelief(BAYES)
    z.update(_m(np.zeros(3)), T0)
    assert not z.belief.any() and z.label == "unknown" and z.signature() is None
    z.update(np.array([NAN, 0.9, NAN, NAN]), T0 + DT_NS)
    assert not z.belief.any() and z.label == "unknown" and not z.known.any()


def test_the_belief_never_reaches_one_and_contrary_evidence_always_turns_it():
    s = BAYES
    b = ClassBelief(s)
    t, _ = _feed(b, HELI, 2000, T0)  # 400 s of certain helicopter windows
    floor = s.score_floor ** s.temper * (1 - math.exp(-s.change_rate_hz * DT_NS * 1e-9)) / 3
    assert b.belief.max() < 1.0
    assert b.belief[b.known].min() >= floor * (1 - 1e-9)  # the bound of the module docstring
    _, labels = _feed(b, BIRD, 10, t)  # certain contrary windows flip it after a few
    assert labels[:2] == ["helicopter", "helicopter"] and labels[-1] == "bird"
    assert labels.index("bird") <= 6


def test_the_bayes_step_is_a_tempered_product_with_class_dynamics():
    p = np.array([0.7, 0.2, 0.1])
    f = np.array([0.5, 0.5, 0.0])
    # no time, no tempering: plain Bayes with the floor standing in for the zero
    post = bayes_class_step(p, f, 0.0, 1.0, 1.0, 0.01)
    ref = p * np.array([0.5, 0.5, 0.01])
    np.testing.assert_allclose(post, ref / ref.sum())
    # a long gap forgets the past: the prior is uniform again
    np.testing.assert_allclose(bayes_class_step(p, np.ones(3), 1e4, 1.0, 0.5, 0.01), np.full(3, 1 / 3))
    # the exponent flattens a window's evidence
    sharp = bayes_class_step(np.full(3, 1 / 3), f, 0.0, 0.0, 1.0, 0.01)
    flat = bayes_class_step(np.full(3, 1 / 3), f, 0.0, 0.0, 0.3, 0.01)
    assert flat[2] > sharp[2] and flat.sum() == pytest.approx(1.0)


def test_ema_mode_keeps_the_moving_average():
    b = ClassBelief(EMA)
    b.update(_m([0.9, 0.1, 0.0]), T0)
    b.update(_m([0.1, 0.9, 0.0]), T0 + 400_000_000)  # one time constant later
    a = 1 - math.exp(-1.0)
    np.testing.assert_allclose(b.belief[:3], (1 - a) * np.array([0.9, 0.1, 0.0]) + a * np.array([0.1, 0.9, 0.0]))
    assert b.belief[3] == 0 and not b.known[3]
    assert b.label == "helicopter"  # quadrotor leads now, but not yet for sustain_s


def test_the_association_signature_is_the_moving_average_in_either_mode():
    for s in (BAYES, EMA):
        b = ClassBelief(s)
        assert b.signature() is None
        _feed(b, [0.6, 0.3, 0.1], 3, T0)
        np.testing.assert_allclose(b.signature(), [0.6, 0.3, 0.1, NAN])


# -- a class some sensors cannot score (airplane: the radar knows none) ----------------------

AIRPLANE = CLASSES.index("airplane")


def _three_class_filter(windows, s=BAYES) -> np.ndarray:
    """The shipped three-class filter written out with bayes_class_step (the pre-airplane belief)."""
    post = None
    for k, f in enumerate(windows):
        prior = np.full(3, 1 / 3) if post is None else post
        post = bayes_class_step(prior, np.asarray(f, float), 0.0 if post is None else DT_NS * 1e-9,
                                s.change_rate_hz, s.temper, s.score_floor)
    return post


def test_with_no_airplane_scored_the_belief_is_the_three_class_filter_to_the_bit():
    windows = [[0.6, 0.3, 0.1], [0.5, 0.4, 0.1], [0.2, 0.7, 0.1], [0.7, 0.2, 0.1]] * 5
    b = ClassBelief(BAYES)
    for k, f in enumerate(windows):
        b.update(_m(f), T0 + k * DT_NS)
    assert b.belief[:3].tobytes() == _three_class_filter(windows).tobytes()
    assert b.belief[AIRPLANE] == 0 and not b.known[AIRPLANE] and b.known[:3].all()


def test_a_class_first_scored_later_enters_as_if_it_had_had_a_flat_likelihood_all_along():
    """The belief is the four-class filter, windows without airplane being flat for it,
    conditioned on the classes scored so far: once airplane is scored, the two agree."""
    early = [[0.6, 0.3, 0.1, NAN], [0.5, 0.4, 0.1, NAN], [0.55, 0.35, 0.1, NAN]]
    late = [[0.2, 0.1, 0.1, 0.6], [0.6, 0.2, 0.1, NAN], [0.1, 0.1, 0.1, 0.7]]
    b = ClassBelief(BAYES)
    post = np.full(4, 1 / 4)
    for k, f in enumerate(early + late):
        b.update(np.array(f), T0 + k * DT_NS)
        post = bayes_class_step(post, np.array(f), 0.0 if k == 0 else DT_NS * 1e-9,
                                BAYES.change_rate_hz, BAYES.temper, BAYES.score_floor)
        if k == len(early) - 1:  # before airplane is scored: the conditional on the three
            np.testing.assert_allclose(b.belief[:3], post[:3] / post[:3].sum(), rtol=1e-12)
            assert post[AIRPLANE] == pytest.approx(1 / 4)  # a flat likelihood left it where it was
    np.testing.assert_allclose(b.belief, post, rtol=1e-12)
    assert b.known.all()


def test_a_window_that_cannot_score_a_class_neither_raises_nor_lowers_its_probability():
    s = BAYES
    p = np.array([0.2, 0.1, 0.1, 0.6])
    post = bayes_class_step(p, np.array([0.9, 0.05, 0.05, NAN]), 0.0, s.change_rate_hz, s.temper, s.score_floor)
    assert post[AIRPLANE] == pytest.approx(0.6)  # the radar's helicopter evidence is not evidence against airplane
    assert post[0] > 0.2 and post.sum() == pytest.approx(1.0)
    # an airplane track keeps its label through radar windows that know no airplanes
    b = ClassBelief(s)
    t, _ = _feed(b, [0.1, 0.05, 0.05, 0.8], 20, T0)
    assert b.label == "airplane"
    before = b.belief[AIRPLANE]
    _, labels = _feed(b, [0.4, 0.3, 0.3, NAN], 20, t)
    stay = math.exp(-s.change_rate_hz * 20 * DT_NS * 1e-9)  # only the class dynamics move it
    assert set(labels) == {"airplane"}
    assert b.belief[AIRPLANE] == pytest.approx(stay * before + (1 - stay) / 4, rel=1e-9)


def test_ema_keeps_a_class_a_window_does_not_score():
    b = ClassBelief(EMA)
    b.update(np.array([0.1, 0.1, 0.1, 0.7]), T0)
    b.update(np.array([0.6, 0.3, 0.1, NAN]), T0 + 400_000_000)
    a = 1 - math.exp(-1.0)
    assert b.scores_ema[AIRPLANE] == pytest.approx(0.7)
    np.testing.assert_allclose(b.scores_ema[:3], (1 - a) * np.array([0.1, 0.1, 0.1]) + a * np.array([0.6, 0.3, 0.1]))
    b.update(np.array([0.6, 0.3, 0.1, 0.1]), T0 + 800_000_000)  # airplane's own clock: 0.8 s, two time constants
    a2 = 1 - math.exp(-2.0)
    assert b.scores_ema[AIRPLANE] == pytest.approx((1 - a2) * 0.7 + a2 * 0.1)


def test_sensor_fusion_with_a_four_class_camera_and_the_radar_table_without_airplane(tmp_path):
    cam_table = tmp_path / "camera.json"
    cam_table.write_text(json.dumps({"recall": {"helicopter": 0.9, "quadrotor": 0.9, "bird": 0.8, "airplane": 0.95}}))
    table = load_weight_table(f"radar={ROOT / 'deploy/models/radar_recall_precision.json'},camera={cam_table}",
                              "recall")
    assert np.isnan(table.row("rad0", "radar")[AIRPLANE])  # the radar is not weighed for airplanes
    kinds = {"cam0": "camera", "rad0": "radar"}
    cam, rad = np.array([0.1, 0.05, 0.05, 0.8]), np.array([0.7, 0.2, 0.1, NAN])
    for rule in ("max", "min", "mean", "product", "recall", "accuracy"):
        sf = SensorFusion(rule, recall=table, precision=table)
        F = sf.fuse({"cam0": cam, "rad0": rad}, kinds)
        assert np.isfinite(F).all() and (F >= 0).all() and (F <= 1).all()
        # with the radar alone, airplane has no fused score at all
        assert np.isnan(sf.fuse({"rad0": rad}, kinds)[AIRPLANE])
    assert SensorFusion("max").fuse({"rad0": None}, kinds) is None


