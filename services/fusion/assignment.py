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
    if (allowed.sum(0) <= 1).all() and (allowed.sum(1) <= 1).all():
        # no two candidates share a row or a column: the optimum takes every one of them
        rows, cols = np.nonzero(allowed)
        matches = list(zip(rows.tolist(), cols.tolist()))
    else:
        rows, cols = linear_sum_assignment(np.where(allowed, c, _BIG))
        matches = [(int(r), int(k)) for r, k in zip(rows, cols) if allowed[r, k]]
    mr = {r for r, _ in matches}
    mc = {k for _, k in matches}
    return matches, [r for r in range(R) if r not in mr], [k for k in range(C) if k not in mc]


def gated_assignment_blocks(cost, gate: float, block_sizes) -> list[tuple[int, int]]:
    """:func:`gated_assignment` run on each block of consecutive columns on its own.

    One block is one sensor frame (at most one detection per track per frame): the same
    rows compete for each block's columns separately. Blocks where no two allowed entries
    share a row or a column (the usual case) are settled together without a Hungarian
    solve; the others go through :func:`gated_assignment`.

    Parameters
    ----------
    cost : (R, C) array_like; NaN or inf means "impossible".
    gate : entries above this are impossible.
    block_sizes : column counts of the blocks, left to right; they sum to C.

    Returns
    -------
    matches : list of (row, col) with col in the whole matrix, ordered by block, then row.
    """
    c = np.asarray(cost, float)
    sizes = np.asarray(block_sizes, int)
    if c.ndim != 2 or c.shape[0] == 0 or c.shape[1] == 0:
        return []
    if sizes.sum() != c.shape[1] or (sizes < 0).any():
        raise ValueError(f"block sizes {sizes.tolist()} do not split {c.shape[1]} columns")
    allowed = np.isfinite(c) & (c <= gate)
    block_of = np.repeat(np.arange(len(sizes)), sizes)                        # (C,)
    in_block = block_of[:, None] == np.arange(len(sizes))                     # (C, K)
    per_row = allowed.astype(float) @ in_block                               # allowed per (row, block)
    col_clash = (allowed.sum(0) > 1) @ in_block
    clash = (per_row > 1).any(0) | col_clash                                 # (K,) blocks needing a solve
    rows, cols = np.nonzero(allowed & ~clash[block_of][None])
    found = list(zip(block_of[cols].tolist(), rows.tolist(), cols.tolist()))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    for k in np.flatnonzero(clash):
        lo = int(starts[k])
        m, _, _ = gated_assignment(c[:, lo:lo + sizes[k]], gate)
        found += [(int(k), r, lo + j) for r, j in m]
    found.sort()
    return [(r, j) for _, r, j in found]
