"""Decision-level fusion: the paper's eq. 7-12.

``scores[i, j]`` is sensor i's score for class j, in [0, 1]. A sensor that saw nothing
contributes no row. The fused vector ``F[j]`` is max_i, min_i, mean_i or prod_i of
``scores[i, j]``, or sum_i scores[i, j] * U[i, j] (``recall``) or sum_i scores[i, j] *
V[i, j] (``accuracy``, the paper's "accuracy rate": per-class precision). The decision
is argmax_j F[j]. Pure numpy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RULES", "fuse", "improvement"]

RULES = ("max", "min", "mean", "product", "recall", "accuracy")


def fuse(scores, rule: str, recall=None, precision=None) -> tuple[int, np.ndarray]:
    """Fuse per-sensor class scores.

    Parameters
    ----------
    scores : (N, M) array_like in [0, 1]; N sensors, M classes; N >= 1.
    rule : one of :data:`RULES`.
    recall : (N, M) U[i, j], needed for ``rule="recall"``.
    precision : (N, M) V[i, j], needed for ``rule="accuracy"``.

    Returns
    -------
    winner : int, index of the winning class (argmax of the fused vector; ties go to the
        lowest index).
    fused : (M,) ndarray, the fused score vector.
    """
    P = np.atleast_2d(np.asarray(scores, float))
    if P.ndim != 2 or P.shape[0] < 1 or P.shape[1] < 1:
        raise ValueError(f"scores must be (N>=1, M>=1), got shape {P.shape}")
    if not np.all(np.isfinite(P)) or P.min() < 0 or P.max() > 1:
        raise ValueError("scores must be finite and within [0, 1]")
    if rule == "max":
        F = P.max(axis=0)
    elif rule == "min":
        F = P.min(axis=0)
    elif rule == "mean":
        F = P.mean(axis=0)
    elif rule == "product":
        F = P.prod(axis=0)
    elif rule in ("recall", "accuracy"):
        W = recall if rule == "recall" else precision
        if W is None:
            raise ValueError(f"rule {rule!r} needs its per-sensor, per-class weight table")
        W = np.atleast_2d(np.asarray(W, float))
        if W.shape != P.shape:
            raise ValueError(f"weight table shape {W.shape} does not match scores {P.shape}")
        F = (P * W).sum(axis=0)
    else:
        raise ValueError(f"unknown rule {rule!r}; expected one of {RULES}")
    return int(np.argmax(F)), F


def improvement(fused_score: float, weaker_score: float) -> float:
    """The paper's "improved accuracy": (fused - weaker) / weaker."""
    if weaker_score <= 0:
        raise ValueError("the weaker sensor's score must be positive")
    return (fused_score - weaker_score) / weaker_score
