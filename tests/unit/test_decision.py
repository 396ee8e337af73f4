"""The paper's Tables 1-3 reproduced from their YOLOv3 and radar rows (max rule).

The tables print only the score each sensor gave the true class. The rest of each
sensor's score vector is spread evenly over the other two classes (an assumption the
paper does not contradict); a "Failed" sensor contributes no row.
"""

import numpy as np
import pytest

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
        fuse([[np.nan, 0, 0]], "max")
    assert set(RULES) == {"max", "min", "mean", "product", "recall", "accuracy"}


def test_single_sensor_passes_through():
    for rule in ("max", "min", "mean", "product"):
        w, F = fuse([[0.1, 0.8, 0.1]], rule)
        assert w == 1 and F == pytest.approx([0.1, 0.8, 0.1])
