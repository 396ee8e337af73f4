"""Multi-target metrics: GOSPA, RMSE, identity switches. Pure numpy/scipy.

GOSPA (Rahmathullah, Garcia-Fernandez, Svensson 2017) with ``alpha = 2``: for estimates X
and truths Y, ``d = (min_assignment sum d(x, y)^p [d < c] + c^p / 2 (#missed + #false))^(1/p)``,
cut-off ``c`` metres, order ``p``; also returned split into localisation, missed and false
parts (the same decomposition Stone Soup reports).
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["gospa", "identity_switches", "rmse"]


def gospa(estimates_enu_m, truths_enu_m, c_m: float = 10.0, p: int = 2) -> dict:
    """GOSPA between two point sets.

    Parameters
    ----------
    estimates_enu_m : (N, 3); truths_enu_m : (M, 3), site ENU metres.
    c_m : cut-off distance, metres; p : order.

    Returns
    -------
    {"distance", "localisation", "missed", "false", "assigned"} (distances in metres,
    the last three as counts); the components satisfy
    ``distance^p = localisation^p + c^p / 2 * (missed + false)``.
    """
    X = np.asarray(estimates_enu_m, float).reshape(-1, 3)
    Y = np.asarray(truths_enu_m, float).reshape(-1, 3)
    n, m = len(X), len(Y)
    if n == 0 or m == 0:
        miss, false = m, n
        d = (c_m**p / 2 * (miss + false)) ** (1 / p)
        return {"distance": float(d), "localisation": 0.0, "missed": miss, "false": false, "assigned": 0}
    D = np.linalg.norm(X[:, None] - Y[None], axis=-1)
    cost = np.minimum(D, c_m) ** p
    rows, cols = linear_sum_assignment(cost)
    ok = D[rows, cols] < c_m
    loc = float(np.sum(D[rows, cols][ok] ** p))
    assigned = int(ok.sum())
    missed, false = m - assigned, n - assigned
    total = loc + c_m**p / 2 * (missed + false)
    return {"distance": float(total ** (1 / p)), "localisation": float(loc ** (1 / p)), "missed": missed,
            "false": false, "assigned": assigned}


def rmse(errors_m) -> float | None:
    """Root mean square of error vectors (N, 3) or distances (N,); None when empty."""
    e = np.asarray(errors_m, float)
    if e.size == 0:
        return None
    sq = np.sum(e**2, axis=-1) if e.ndim == 2 else e**2
    return float(np.sqrt(np.mean(sq)))


def identity_switches(assignments: dict[int, list[tuple[int, int]]]) -> int:
    """Changes of track id along each target's time-ordered (t_ns, track_id) matches."""
    n = 0
    for seq in assignments.values():
        ids = [tid for _, tid in sorted(seq)]
        n += sum(1 for a, b in pairwise(ids) if a != b)
    return n
