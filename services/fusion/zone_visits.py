"""Per-track zone visit state as zone bit masks, and the zone rules as bit masks per rule.

:class:`VisitTable` is :class:`services.fusion.zone_events.ZoneMonitor`'s memory between
windows: per track a :class:`Visit` whose zone sets are Python ints, bit ``zi`` for zone
``zi`` of the site's ``[[zones]]`` (at most 64). :class:`RuleMasks` holds the zones' rules
the same way, so that a window's state machine for one track is a few integer operations
per rule instead of numpy operations over small (tracks, zones, rules) arrays (a fusion step
has ~10 tracks x 10 zones: there the cost of a numpy call, not the arithmetic, dominates).
"""

from __future__ import annotations

from collections.abc import Iterator

__all__ = ["RuleMasks", "Visit", "VisitTable", "bits_of"]


def bits_of(mask: int) -> Iterator[int]:
    """The set bits of ``mask`` (>= 0), lowest first: zone indices in zone order."""
    while mask:
        low = mask & -mask
        yield low.bit_length() - 1
        mask ^= low


class Visit:
    """One track against every zone: inside, announced, approach as zone masks; fired: per rule
    index, the zones where that rule fired in the current visit; since_ns: (Z,) capture ns of entry."""

    __slots__ = ("announced", "approach", "fired", "inside", "since_ns")

    def __init__(self, z_n: int, r_n: int):
        self.inside = self.announced = self.approach = 0
        self.fired = [0] * r_n
        self.since_ns = [0] * z_n


class VisitTable:
    """Every track's :class:`Visit` by track id; ``get`` makes a cleared one for a new id."""

    def __init__(self, z_n: int, r_n: int):
        self.z_n, self.r_n = z_n, r_n
        self.slot: dict[int, Visit] = {}

    def get(self, track_id: int) -> Visit:
        v = self.slot.get(track_id)
        if v is None:
            v = self.slot[track_id] = Visit(self.z_n, self.r_n)
        return v

    def drop(self, track_id: int) -> Visit | None:
        return self.slot.pop(track_id, None)

    def __contains__(self, track_id: int) -> bool:
        return track_id in self.slot


class RuleMasks:
    """The zones' rules by rule index ``ri`` (the ``ri``-th rule of each zone; R = the most rules of a zone).

    cls[ri][label] : zones whose rule ``ri`` names the label (index in ``labels``); instant[ri],
    timed[ri] : zones whose rule ``ri`` has ``min_inside_s`` 0 / > 0; groups : (min_confidence,
    speed low, speed high, masks per ri) for each distinct threshold triple; min_ns[zi][ri] :
    ``min_inside_s`` in ns; rank[zi][ri] : severity rank, and const_rank[ri] that rank where every
    zone's rule ``ri`` has the same (else None).
    """

    def __init__(self, zones: list, labels: tuple[str, ...], rank_of: dict[str, int]):
        self.r_n = r_n = max((len(z.rules) for z in zones), default=1)
        self.cls = [[0] * len(labels) for _ in range(r_n)]
        self.instant, self.timed = [0] * r_n, [0] * r_n
        self.min_ns = [[0.0] * r_n for _ in zones]
        self.rank = [[0] * r_n for _ in zones]
        groups: dict[tuple[float, float, float], list[int]] = {}
        for zi, z in enumerate(zones):
            bit = 1 << zi
            for ri, r in enumerate(z.rules):
                for c in r.classes:
                    self.cls[ri][labels.index(c)] |= bit
                self.min_ns[zi][ri] = r.min_inside_s * 1e9
                if self.min_ns[zi][ri] > 0:
                    self.timed[ri] |= bit
                else:
                    self.instant[ri] |= bit
                self.rank[zi][ri] = rank_of[r.severity]
                lo, hi = r.speed_mps
                groups.setdefault((float(r.min_confidence), float(lo), float(hi)), [0] * r_n)[ri] |= bit
        self.groups = [(c, lo, hi, masks) for (c, lo, hi), masks in groups.items()]
        self.by_label = [[self.cls[ri][li] for ri in range(r_n)] for li in range(len(labels))]
        self._none = [0] * r_n
        self.const_rank = []
        for ri in range(r_n):
            ranks = {self.rank[zi][ri] for zi, z in enumerate(zones) if ri < len(z.rules)}
            self.const_rank.append(ranks.pop() if len(ranks) == 1 else None)

    def match(self, label: int, confidence: float, speed_mps: float) -> tuple[list[int], int]:
        """Per rule index, the zones whose rule matches a track of this label, belief confidence and
        speed; and their union."""
        ok = None
        for c, lo, hi, masks in self.groups:
            if confidence >= c and speed_mps >= lo and speed_mps <= hi:
                ok = masks if ok is None else [a | b for a, b in zip(ok, masks)]
        if ok is None:
            return self._none, 0
        match, any_match = [], 0
        for a, b in zip(ok, self.by_label[label]):
            match.append(a & b)
            any_match |= a & b
        return match, any_match

    def top_rank(self, ri: int, mask: int) -> int:
        """The highest severity rank of rule ``ri`` over the zones in ``mask`` (non-empty)."""
        r = self.const_rank[ri]
        return r if r is not None else max(self.rank[zi][ri] for zi in bits_of(mask))
