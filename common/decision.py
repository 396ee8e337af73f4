"""Decision-level fusion: the paper's eq. 7-12, with classes a sensor cannot score.

``scores[i, j]`` is sensor i's score for class j, in [0, 1], or NaN where sensor i cannot
score class j (it has no notion of it: the radar's classifier knows no airplanes). A
sensor that saw nothing contributes no row. When every sensor scores every class the
fused vector ``F[j]`` is the paper's: max_i, min_i, mean_i or prod_i of ``scores[i, j]``,
or sum_i scores[i, j] * U[i, j] (``recall``) or sum_i scores[i, j] * V[i, j]
(``accuracy``, the paper's "accuracy rate": per-class precision). The decision is
argmax_j F[j]. Pure numpy.

A class one sensor cannot score gets no evidence for or against it from that sensor:
the silent sensor is taken to agree with the ``n_j`` sensors that do score class j (of
the window's ``n``), its missing entry being the rule's own average of theirs (the
arithmetic mean; the geometric mean for the product). Rule by rule:

=========  =====================================================================
max        max over the sensors that score j (the missing entry, their mean, is never above it)
min        min over the sensors that score j (no veto from a sensor with no opinion)
mean       mean over the sensors that score j
product    (prod over the sensors that score j) ** (n / n_j): the same number of factors
           as a class every sensor scores, so a missing factor is neither 1 (certainty,
           evidence for) nor 0 (evidence against)
recall,    (n / n_j) * sum over the sensors that score j of scores * weights: the weights
accuracy   renormalised to the n sensors; a NaN weight (a weight table without the
           class for that sensor) makes that sensor's term missing the same way
=========  =====================================================================

A class no sensor scores has no fused score: ``F[j]`` is NaN (absent on the wire), and
the decision is over the scored classes. Where nothing is missing the arithmetic is the
paper rules' own, bit for bit.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RULES", "fuse", "improvement"]

RULES = ("max", "min", "mean", "product", "recall", "accuracy")


def fuse(scores, rule: str, recall=None, precision=None) -> tuple[int, np.ndarray]:
    """Fuse per-sensor class scores.

    Parameters
    ----------
    scores : (N, M) array_like in [0, 1], NaN where a sensor cannot score a class;
        N sensors, M classes; N >= 1.
    rule : one of :data:`RULES`.
    recall : (N, M) U[i, j], needed for ``rule="recall"`` (NaN: sensor i is not weighed for class j).
    precision : (N, M) V[i, j], needed for ``rule="accuracy"`` (likewise).

    Returns
    -------
    winner : int, index of the winning class (argmax of the fused vector over the classes
        some sensor scored; ties go to the lowest index); -1 when no sensor scored any class.
    fused : (M,) ndarray, the fused score vector (NaN for a class no sensor scored).
    """
    P = np.atleast_2d(np.asarray(scores, float))
    if P.ndim != 2 or P.shape[0] < 1 or P.shape[1] < 1:
        raise ValueError(f"scores must be (N>=1, M>=1), got shape {P.shape}")
    missing = np.isnan(P)
    if np.isinf(P).any() or P[~missing].min(initial=0.0) < 0 or P[~missing].max(initial=0.0) > 1:
        raise ValueError("scores must be within [0, 1] (NaN: the sensor cannot score the class)")
    W = None
    if rule in ("recall", "accuracy"):
        W = recall if rule == "recall" else precision
        if W is None:
            raise ValueError(f"rule {rule!r} needs its per-sensor, per-class weight table")
        W = np.atleast_2d(np.asarray(W, float))
        if W.shape != P.shape:
            raise ValueError(f"weight table shape {W.shape} does not match scores {P.shape}")
        if np.isinf(W).any():
            raise ValueError("weights must be finite (NaN: the sensor is not weighed for the class)")
        missing = missing | np.isnan(W)
    elif rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; expected one of {RULES}")
    F = _complete(P, W, rule) if not missing.any() else _partial(P, W, rule, missing)
    if np.isnan(F).all():
        return -1, F
    return int(np.nanargmax(F)), F


def _complete(P: np.ndarray, W: np.ndarray | None, rule: str) -> np.ndarray:
    """The paper's rules, every sensor scoring every class."""
    if rule == "max":
        return P.max(axis=0)
    if rule == "min":
        return P.min(axis=0)
    if rule == "mean":
        return P.mean(axis=0)
    if rule == "product":
        return P.prod(axis=0)
    return (P * W).sum(axis=0)


def _partial(P: np.ndarray, W: np.ndarray | None, rule: str, missing: np.ndarray) -> np.ndarray:
    """The rules with missing entries (module docstring): per class over the sensors that score it."""
    n = P.shape[0]
    n_j = (~missing).sum(axis=0)
    none = n_j == 0
    share = n / np.maximum(n_j, 1)
    if rule == "max":
        F = np.where(missing, -np.inf, P).max(axis=0)
    elif rule == "min":
        F = np.where(missing, np.inf, P).min(axis=0)
    elif rule == "mean":
        F = np.where(missing, 0.0, P).sum(axis=0) / np.maximum(n_j, 1)
    elif rule == "product":
        F = np.where(missing, 1.0, P).prod(axis=0) ** share
    else:
        F = np.where(missing, 0.0, P * np.nan_to_num(W)).sum(axis=0) * share
    return np.where(none, np.nan, F)


def improvement(fused_score: float, weaker_score: float) -> float:
    """The paper's "improved accuracy": (fused - weaker) / weaker."""
    if weaker_score <= 0:
        raise ValueError("the weaker sensor's score must be positive")
    return (fused_score - weaker_score) / weaker_score
