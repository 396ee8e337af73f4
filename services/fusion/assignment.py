"""Gated global-nearest-neighbour assignment (Hungarian) and the chi-square gate table.

Association speaks in indices: :func:`gated_assignment` returns ``(matches,
unmatched_rows, unmatched_cols)``, with ``scipy.optimize.linear_sum_assignment``
underneath. Costs above the gate (or not finite) can never be matched. Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

__all__ = ["chi2_gate", "gate_probability", "gated_assignment"]

_BIG = 1e12


def gate_probability(gate_chi2: float, dof: int) -> float:
    """Probability mass inside a chi-square gate."""
    return float(chi2.cdf(gate_chi2, dof))


def chi2_gate(probability: float, dof: int) -> float:
    """The chi-square gate holding ``probability`` of a ``dof``-dimensional Gaussian."""
    return float(chi2.ppf(probability, dof))


def gated_assignment(cost, gate: float) -> tuple[list[tuple[int, int]], list[int], list[int]]:
    """Minimum-cost one-to-one assignment among entries with ``cost <= gate``.

    Parameters
    ----------
    cost : (R, C) array_like; NaN or inf means "impossible".
    gate : entries above this are impossible.

    Returns
    -------
    matches : list of (row, col); unmatched_rows, unmatched_cols : index lists.
    """
    c = np.asarray(cost, float)
    R, C = c.shape if c.ndim == 2 else (0, 0)
    if R == 0 or C == 0:
        return [], list(range(R)), list(range(C))
    allowed = np.isfinite(c) & (c <= gate)
    if not allowed.any():
        return [], list(range(R)), list(range(C))
    work = np.where(allowed, c, _BIG)
    rows, cols = linear_sum_assignment(work)
    matches = [(int(r), int(k)) for r, k in zip(rows, cols) if allowed[r, k]]
    mr = {r for r, _ in matches}
    mc = {k for _, k in matches}
    return matches, [r for r in range(R) if r not in mr], [k for k in range(C) if k not in mc]
