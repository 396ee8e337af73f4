"""Scoring a city run: id continuity at cell-owner borders, duplicates, latency. Evaluator only.

The truth comes from the scenario (:func:`services.city.feed.city_targets`, recomputed from
the seed), never from an agent. Inputs are the city picture's track lists as the operator
received them.

* association: per track list, confirmed ranged tracks to truth targets by
  ``linear_sum_assignment`` on the distance at each track's own stamp, within ``gate_m``;
* a **border crossing** is a truth target passing from a cell of one owner shard to a cell
  of another (the owners as the run had them); it *keeps its id* when the track assigned
  to it in the last list before the crossing is the track assigned in every list of the
  ``window_s`` after it where it is tracked; crossings without a track on one side are
  counted as ``untracked``, not as kept;
* a **duplicate** is a truth target with two or more confirmed tracks within ``gate_m``
  in one list that are nearer to it than to any other target; episodes longer than
  ``dup_min_s`` are counted.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["assign_lists", "border_crossings", "duplicates", "percentiles", "takeover_continuity"]


def assign_lists(lists, truth_at, gate_m: float = 25.0):
    """For each (arrival_ns, TrackList): (t_s, {truth index: track id}, {truth index: n tracks near}), a track
    near the target it is nearest to, within ``gate_m``.

    ``truth_at(stamp_ns) -> (n, 3)`` truth positions at a capture stamp.
    """
    out = []
    for _, tl in lists:
        trs = [t for t in tl.tracks if t.state == "confirmed" and t.p_enu_m is not None]
        t_s = tl.stamp_ns * 1e-9
        if not trs:
            out.append((t_s, {}, {}))
            continue
        D = np.array([np.linalg.norm(truth_at(t.stamp_ns) - np.asarray(t.p_enu_m), axis=1) for t in trs])  # (T, n)
        rows, cols = linear_sum_assignment(np.where(D < gate_m, D, 1e6))
        got = {int(c): trs[r].track_id for r, c in zip(rows, cols) if D[r, c] < gate_m}
        # each track counts for the truth target nearest to it: two targets passing within the gate of each
        # other, each with its own track, are not a duplicate
        nearest = D.argmin(axis=1)
        inside = D[np.arange(len(trs)), nearest] < gate_m
        near = {int(j): int(k) for j, k in enumerate(np.bincount(nearest[inside], minlength=D.shape[1])) if k}
        out.append((t_s, got, near))
    return out


def border_crossings(assigned, owner_series, window_s: float = 3.0) -> dict:
    """Crossings and whether each kept its id.

    ``owner_series``: {truth index: [(t_s, cell, owner shard)]} sampled along the truth path;
    a crossing is a change of cell that changes the owner (a take-over changes the owner of
    the same cell: see :func:`takeover_continuity`).
    """
    times = np.array([a[0] for a in assigned]) if assigned else np.zeros(0)
    kept = changed = untracked = 0
    examples = []
    for j, series in owner_series.items():
        for (t0, c0, s0), (t1, c1, s1) in pairwise(series):
            if c0 == c1 or s0 == s1 or s0 is None or s1 is None:
                continue
            tc = 0.5 * (t0 + t1)
            before, after = _ids_around(assigned, times, j, tc, tc, window_s)
            if not before or not after:
                untracked += 1
                continue
            if all(a == before[-1] for a in after):
                kept += 1
            else:
                changed += 1
                examples.append({"target": j, "t_s": round(tc, 2), "from": f"{s0}->{s1}",
                                 "id_before": before[-1], "ids_after": sorted(set(after))})
    n = kept + changed
    return {"crossings_tracked": n, "kept_id": kept, "changed_id": changed, "untracked": untracked,
            "continuity_pct": round(100.0 * kept / n, 2) if n else None, "changed_examples": examples[:10]}


def _ids_around(assigned, times, j: int, t_before: float, t_after: float, window_s: float):
    before = [assigned[i][1].get(j) for i in np.nonzero((times >= t_before - window_s) & (times < t_before))[0]]
    after = [assigned[i][1].get(j) for i in np.nonzero((times > t_after) & (times <= t_after + window_s))[0]]
    return [x for x in before if x is not None], [x for x in after if x is not None]


def takeover_continuity(assigned, targets: list[int], t_kill_s: float, window_s: float = 3.0) -> dict:
    """Of the truth ``targets`` in the killed shard's cells at ``t_kill_s``: how many kept their id."""
    times = np.array([a[0] for a in assigned]) if assigned else np.zeros(0)
    kept = changed = untracked = 0
    for j in targets:
        before, after = _ids_around(assigned, times, j, t_kill_s, t_kill_s, window_s)
        if not before or not after:
            untracked += 1
        elif all(a == before[-1] for a in after):
            kept += 1
        else:
            changed += 1
    n = kept + changed
    return {"targets_tracked": n, "kept_id": kept, "changed_id": changed, "untracked": untracked,
            "continuity_pct": round(100.0 * kept / n, 2) if n else None}


def duplicates(assigned, dup_min_s: float = 1.0) -> dict:
    """Episodes of one truth target with >= 2 confirmed tracks near it, and those over ``dup_min_s``."""
    open_since: dict[int, float] = {}
    last_t = None
    episodes = []
    for t_s, _, near in assigned:
        for j in list(open_since):
            if near.get(j, 0) < 2:
                episodes.append(last_t - open_since.pop(j))
        for j, k in near.items():
            if k >= 2 and j not in open_since:
                open_since[j] = t_s
        last_t = t_s
    episodes += [last_t - t for t in open_since.values()] if last_t is not None else []
    return {"episodes": len(episodes), "over_min": sum(e > dup_min_s for e in episodes),
            "longest_s": round(max(episodes), 2) if episodes else 0.0, "min_s": dup_min_s}


def percentiles(values_ms) -> dict:
    v = np.asarray(list(values_ms), float)
    if not len(v):
        return {"count": 0}
    return {"count": len(v), "p50_ms": round(float(np.percentile(v, 50)), 1),
            "p99_ms": round(float(np.percentile(v, 99)), 1), "max_ms": round(float(v.max()), 1)}
