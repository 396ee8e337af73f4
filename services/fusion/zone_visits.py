"""Per-track zone visit state: one row of arrays per track, reused through a free list.

:class:`VisitTable` is :class:`services.fusion.zone_events.ZoneMonitor`'s memory between
windows (Z zones, R rules at most per zone); gathering a window's rows is one fancy index
per array instead of stacking per-track arrays.
"""

from __future__ import annotations

import numpy as np

__all__ = ["VisitTable"]


class VisitTable:
    """Every track's state with respect to every zone, one row per track (a free list of rows).

    inside, announced, approach : (N, Z) bool; since_ns : (N, Z) int64 capture time of entry;
    fired : (N, Z, R) bool, the rules that fired in the current visit. ``rows(ids)`` gives the
    rows of track ids (new ones cleared); ``drop(id)`` frees a row and returns its
    (inside, announced) state.
    """

    def __init__(self, z_n: int, r_n: int, capacity: int = 64):
        self.z_n, self.r_n = z_n, r_n
        self.slot: dict[int, int] = {}
        self._free: list[int] = []
        self._alloc(capacity)

    def _alloc(self, cap: int) -> None:
        old = getattr(self, "inside", None)
        new = {"inside": np.zeros((cap, self.z_n), bool), "since_ns": np.zeros((cap, self.z_n), np.int64),
               "announced": np.zeros((cap, self.z_n), bool), "approach": np.zeros((cap, self.z_n), bool),
               "fired": np.zeros((cap, self.z_n, self.r_n), bool)}
        n_old = 0 if old is None else len(old)
        for name, arr in new.items():
            if n_old:
                arr[:n_old] = getattr(self, name)
            setattr(self, name, arr)
        self._free += list(range(cap - 1, n_old - 1, -1))

    def rows(self, track_ids: list[int]) -> np.ndarray:
        out = np.empty(len(track_ids), np.intp)
        for i, tid in enumerate(track_ids):
            r = self.slot.get(tid)
            if r is None:
                if not self._free:
                    self._alloc(2 * len(self.inside))
                r = self.slot[tid] = self._free.pop()
                self.inside[r] = self.announced[r] = self.approach[r] = False
                self.since_ns[r] = 0
                self.fired[r] = False
            out[i] = r
        return out

    def drop(self, track_id: int) -> tuple[np.ndarray, np.ndarray] | None:
        r = self.slot.pop(track_id, None)
        if r is None:
            return None
        self._free.append(r)
        return self.inside[r].copy(), self.announced[r].copy()

    def __contains__(self, track_id: int) -> bool:
        return track_id in self.slot
