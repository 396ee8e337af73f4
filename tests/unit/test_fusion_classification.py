"""The track's class belief over time (services.fusion.classification.ClassBelief)."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from common.config import ClassificationSettings, FusionSettings
from common.messages import CLASSES
from services.fusion.classification import ClassBelief, bayes_class_step

T0 = 1_700_000_000_000_000_000
DT_NS = 200_000_000  # one fusion window, 0.2 s
HELI, QUAD, BIRD = (np.eye(3)[i] for i in range(3))
BAYES = ClassificationSettings()  # the shipped defaults
EMA = ClassificationSettings(belief="ema")


def _feed(b: ClassBelief, fused, n: int, t_ns: int) -> tuple[int, list[str]]:
    """n windows of the same fused vector, DT_NS apart; the next stamp and the labels after each."""
    labels = []
    for _ in range(n):
        b.update(np.asarray(fused, float), t_ns)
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
    c = (1 - math.exp(-s.change_rate_hz * DT_NS * 1e-9)) / len(CLASSES)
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
    assert np.allclose(b.last_fused, 1 / 3)  # the window's output is still reported as it was
    b.update(np.array([0.2, 0.7, 0.1]), t2)
    # as if the flat windows had never come: the same window after the same gap of capture time
    ref = ClassBelief(BAYES)
    _feed(ref, [0.6, 0.3, 0.1], 5, T0)
    ref.update(np.array([0.2, 0.7, 0.1]), t2)
    np.testing.assert_allclose(b.belief, ref.belief, rtol=1e-12)
    # all-zero windows (no class at all) are flat too
    z = ClassBelief(BAYES)
    z.update(np.zeros(3), T0)
    assert not z.belief.any() and z.label == "unknown" and z.signature() is None


def test_the_belief_never_reaches_one_and_contrary_evidence_always_turns_it():
    s = BAYES
    b = ClassBelief(s)
    t, _ = _feed(b, HELI, 2000, T0)  # 400 s of certain helicopter windows
    floor = s.score_floor ** s.temper * (1 - math.exp(-s.change_rate_hz * DT_NS * 1e-9)) / len(CLASSES)
    assert b.belief.max() < 1.0
    assert b.belief.min() >= floor * (1 - 1e-9)  # the bound of the module docstring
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
    b.update(np.array([0.9, 0.1, 0.0]), T0)
    b.update(np.array([0.1, 0.9, 0.0]), T0 + 400_000_000)  # one time constant later
    a = 1 - math.exp(-1.0)
    np.testing.assert_allclose(b.belief, (1 - a) * np.array([0.9, 0.1, 0.0]) + a * np.array([0.1, 0.9, 0.0]))
    assert b.label == "helicopter"  # quadrotor leads now, but not yet for sustain_s


def test_the_association_signature_is_the_moving_average_in_either_mode():
    for s in (BAYES, EMA):
        b = ClassBelief(s)
        assert b.signature() is None
        _feed(b, [0.6, 0.3, 0.1], 3, T0)
        np.testing.assert_allclose(b.signature(), [0.6, 0.3, 0.1])
