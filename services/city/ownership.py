"""Which live shard owns which cell: rendezvous (highest-random-weight) hashing.

A cell is owned by a live shard of its own district where one is live (locality: the
district's rooftops reach their district router), else by any live shard. Every shard sees the same live set (the shards' Zenoh liveliness tokens) and computes the
same answer, so no coordinator is needed and none can fail. A cell's owner is the live
shard with the highest ``weight(shard, cell)`` (BLAKE2b of both ids); when a shard goes,
only its cells move (each to its own next-ranked shard), and when one comes back it takes
back exactly those cells whose top rank it is.

Limit: ``MAX_OWNERS_PER_CELL = 1``. One shard fuses a cell's detections; neighbours see
the same sensors only in their margins, where they track but neither alert nor publish.
Two fusing owners would fuse the same detections twice into correlated tracks that only
track-to-track fusion could merge, losing the raw-detection fusion inside a unit that
the design keeps; the next-ranked shard is the designated successor instead (it takes
over from the owner's published state). Pure; no I/O.
"""

from __future__ import annotations

import hashlib

__all__ = ["MAX_OWNERS_PER_CELL", "assignment", "home_shards", "owned_cells", "rank", "weight"]

MAX_OWNERS_PER_CELL = 1


def weight(shard_id: str, cell: str) -> int:
    """The rendezvous weight of ``shard_id`` for ``cell`` (a 64-bit integer)."""
    return int.from_bytes(hashlib.blake2b(f"{shard_id}|{cell}".encode(), digest_size=8).digest(), "big")


def rank(cell: str, shards) -> list[str]:
    """``shards`` ordered best first for ``cell`` (ties, impossible in practice, by id)."""
    return sorted(shards, key=lambda s: (-weight(s, cell), s))


def assignment(cells, live, home: dict[str, set[str]] | None = None) -> dict[str, str | None]:
    """{cell: owning shard} over the ``live`` shards (None when no shard is live).

    ``home``: {cell: the shards of its district}; a live home shard is preferred.
    """
    live = sorted(set(live))
    out = {}
    for c in cells:
        local = [s for s in live if home is not None and s in home.get(c, ())]
        pool = local or live
        out[c] = rank(c, pool)[0] if pool else None
    return out


def owned_cells(shard_id: str, cells, live, home: dict[str, set[str]] | None = None) -> set[str]:
    """The cells ``shard_id`` owns when ``live`` are the live shards (it counts as live)."""
    return {c for c, s in assignment(cells, set(live) | {shard_id}, home).items() if s == shard_id}


def home_shards(city) -> dict[str, set[str]]:
    """{cell: the shards configured in its district} of a :class:`common.city_config.City`."""
    by_d: dict[str, set[str]] = {}
    for s in city.config.shards:
        by_d.setdefault(s.district, set()).add(s.id)
    return {c: by_d.get(d, set()) for c, d in city.district_of_cell.items()}
