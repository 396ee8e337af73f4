"""The paper's Tables 1-3 reproduced from their YOLOv3 and radar rows (max rule).

The tables print only the score each sensor gave the true class. The rest of each
sensor's score vector is spread evenly over the other two classes (an assumption the
paper does not contradict); a "Failed" sensor contributes no row.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.decision import RULES, fuse, improvement

HELI, QUAD = 0, 1
M = 3


def _row(true_idx, s):
    r = np.full(M, (1 - s) / (M - 1))
    r[true_idx] = s
    return r


# (true class, YOLOv3 score or None, radar score or None, paper's fused score, paper's improvement or None)
TABLE_1 = [(HELI, 0.96, 0.91, 0.96, 0.055), (QUAD, 0.90, 0.86, 0.90, 0.047),
           (HELI, 0.85, 0.93, 0.93, 0.094), (QUAD, 0.84, 0.92, 0.92, 0.095)]
TABLE_2 = [(HELI, None, 0.95, 0.95, None), (QUAD, 0.09, 0.90, 0.90, None),
           (HELI, 0.05, 0.87, 0.87, None), (QUAD, None, 0.82, 0.82, None)]
TABLE_3 = [(HELI, 0.86, 0.11, 0.86, None), (QUAD, 0.79, None, 0.79, None),
           (HELI, 0.85, None, 0.85, None), (QUAD, 0.74, None, 0.74, None)]


@pytest.mark.parametrize("true_idx,yolo,radar,paper_fused,paper_gain", TABLE_1 + TABLE_2 + TABLE_3)
def test_paper_tables_with_the_max_rule(true_idx, yolo, radar, paper_fused, paper_gain):
    rows = [_row(true_idx, s) for s in (yolo, radar) if s is not None]
    winner, F = fuse(rows, "max")
    assert winner == true_idx
    assert F[true_idx] == pytest.approx(paper_fused)
    if paper_gain is not None:
        weaker = min(yolo, radar)
        assert round(improvement(F[true_idx], weaker), 3) == pytest.approx(paper_gain, abs=0.0006)
    # the fused system is never worse than either sensor on the true class
    assert F[true_idx] >= max(s for s in (yolo, radar) if s is not None) - 1e-12


def test_each_rule_on_a_known_matrix():
    P = np.array([[0.7, 0.2, 0.1], [0.4, 0.5, 0.1]])
    assert fuse(P, "max")[1] == pytest.approx([0.7, 0.5, 0.1])
    assert fuse(P, "min")[1] == pytest.approx([0.4, 0.2, 0.1])
    assert fuse(P, "mean")[1] == pytest.approx([0.55, 0.35, 0.1])
    assert fuse(P, "product")[1] == pytest.approx([0.28, 0.1, 0.01])
    U = np.array([[0.5, 1.0, 1.0], [1.0, 1.0, 1.0]])
    w, F = fuse(P, "recall", recall=U)
    assert F == pytest.approx([0.75, 0.7, 0.2]) and w == 0
    V = np.array([[0.1, 1.0, 1.0], [0.2, 1.0, 1.0]])
    w, F = fuse(P, "accuracy", precision=V)
    assert F == pytest.approx([0.15, 0.7, 0.2]) and w == 1  # precision weighting flips the decision


def test_rules_need_their_tables_and_valid_scores():
    P = [[0.5, 0.5, 0.0]]
    with pytest.raises(ValueError, match="weight table"):
        fuse(P, "recall")
    with pytest.raises(ValueError, match="does not match"):
        fuse(P, "accuracy", precision=[[1.0, 1.0]])
    with pytest.raises(ValueError, match="unknown rule"):
        fuse(P, "vote")
    with pytest.raises(ValueError, match="within"):
        fuse([[1.5, 0, 0]], "max")
    with pytest.raises(ValueError, match="within"):
        fuse([[np.inf, 0, 0]], "max")
    with pytest.raises(ValueError, match="finite"):
        fuse(P, "recall", recall=[[np.inf, 1, 1]])
    assert set(RULES) == {"max", "min", "mean", "product", "recall", "accuracy"}


def test_single_sensor_passes_through():
    for rule in ("max", "min", "mean", "product"):
        w, F = fuse([[0.1, 0.8, 0.1]], rule)
        assert w == 1 and F == pytest.approx([0.1, 0.8, 0.1])


# -- classes a sensor cannot score (NaN): no evidence for or against ------------------------

NAN = np.nan
CAM4 = [0.30, 0.10, 0.05, 0.55]      # a 4-class camera: mostly airplane
RADAR3 = [0.80, 0.15, 0.05, NAN]     # the radar knows no airplanes
U = np.array([[0.9, 0.8, 0.7, 0.6], [0.95, 0.9, 0.85, NAN]])  # the radar's table has no airplane


def test_each_rule_with_a_class_one_sensor_cannot_score():
    P = [CAM4, RADAR3]
    assert fuse(P, "max")[1] == pytest.approx([0.8, 0.15, 0.05, 0.55])
    assert fuse(P, "min")[1] == pytest.approx([0.3, 0.10, 0.05, 0.55])  # the radar cannot veto airplane
    assert fuse(P, "mean")[1] == pytest.approx([0.55, 0.125, 0.05, 0.55])
    # two factors for every class: the radar's missing one is the camera's own (geometric mean)
    assert fuse(P, "product")[1] == pytest.approx([0.24, 0.015, 0.0025, 0.55 ** 2])
    w, F = fuse(P, "recall", recall=U)
    assert F == pytest.approx([0.3 * 0.9 + 0.8 * 0.95, 0.1 * 0.8 + 0.15 * 0.9, 0.05 * 0.7 + 0.05 * 0.85,
                               2 * 0.55 * 0.6])  # the weights renormalised to both sensors
    assert w == 0
    assert fuse(P, "accuracy", precision=U)[1] == pytest.approx(F)


def test_a_class_no_sensor_scores_has_no_fused_score_and_cannot_win():
    for rule in ("max", "min", "mean", "product"):
        w, F = fuse([[0.2, 0.7, 0.1, NAN], [0.3, 0.6, 0.1, NAN]], rule)
        assert w == 1 and np.isnan(F[3]) and np.isfinite(F[:3]).all()
    w, F = fuse([[NAN, NAN, NAN, NAN]], "max")
    assert w == -1 and np.isnan(F).all()


def test_a_weight_table_without_the_class_leaves_that_term_out():
    P = [[0.2, 0.1, 0.1, 0.6], [0.5, 0.3, 0.2, 0.4]]  # both sensors score airplane ...
    W = [[1.0, 1.0, 1.0, 0.5], [1.0, 1.0, 1.0, NAN]]  # ... but only the camera is weighed for it
    assert fuse(P, "recall", recall=W)[1][3] == pytest.approx(2 * 0.6 * 0.5)


_probs = st.floats(0.0, 1.0, allow_nan=False)


@st.composite
def _windows(draw):
    """(N, 3) complete scores, (N, 3) weights, and an (N,) mask of sensors that score a 4th class."""
    n = draw(st.integers(1, 4))
    P = np.array(draw(st.lists(st.lists(_probs, min_size=3, max_size=3), min_size=n, max_size=n)))
    W = np.array(draw(st.lists(st.lists(_probs, min_size=3, max_size=3), min_size=n, max_size=n)))
    extra = np.array(draw(st.lists(_probs, min_size=n, max_size=n)))
    scores_it = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    return P, W, extra, scores_it


def _weights(rule, W):
    return {"recall": W} if rule == "recall" else {"precision": W} if rule == "accuracy" else {}


@settings(max_examples=150, deadline=None)
@given(_windows(), st.sampled_from(RULES))
def test_a_class_nobody_scores_leaves_the_others_bit_for_bit(window, rule):
    """The three-class outputs are the paper rules' own, to the bit, when no sensor scores airplane."""
    P, W, _, _ = window
    w3, F3 = fuse(P, rule, **_weights(rule, W))
    nan_col = np.full((len(P), 1), NAN)
    w4, F4 = fuse(np.hstack([P, nan_col]), rule, **_weights(rule, np.hstack([W, nan_col])))
    assert w4 == w3 and np.isnan(F4[3])
    assert F4[:3].tobytes() == F3.tobytes()


@settings(max_examples=150, deadline=None)
@given(_windows(), st.sampled_from(RULES))
def test_a_silent_sensor_counts_as_agreeing_with_those_that_score_the_class(window, rule):
    """No evidence for or against: the result is the complete rule with the silent sensors'
    entries set to the consensus of the others (their mean; the geometric mean for the product)."""
    P, W, extra, scores_it = window
    col = np.where(scores_it, extra, NAN)
    w_col = np.where(scores_it, 1.0, NAN) if rule in ("recall", "accuracy") else np.ones(len(P))
    _, F = fuse(np.column_stack([P, col]), rule, **_weights(rule, np.column_stack([W, w_col])))
    if not scores_it.any():
        assert np.isnan(F[3])
        return
    known = extra[scores_it]
    consensus = np.exp(np.log(known).mean()) if rule == "product" and known.min() > 0 else \
        (0.0 if rule == "product" else known.mean())
    filled = np.where(scores_it, extra, consensus)
    _, F_full = fuse(np.column_stack([P, filled]), rule, **_weights(rule, np.column_stack([W, np.ones(len(P))])))
    assert F[3] == pytest.approx(F_full[3], rel=1e-9, abs=1e-12)
    assert F[:3] == pytest.approx(F_full[:3], rel=0, abs=0)
