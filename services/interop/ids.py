"""Identifiers the SAPIENT standard asks for: ULIDs for reports, objects and tasks; UUIDs for nodes.

A ULID is 128 bits: 48 bits of milliseconds since the Unix epoch, then 80 random bits,
written as 26 Crockford base-32 characters (sortable by time). :func:`new_ulid` makes one
(ten lines of standard-library code: no dependency for it). The site's node UUID is
derived from the site name (:func:`node_uuid`, uuid5), so a restarted bridge registers as
the same node. :class:`ObjectIds` gives each fused track one object ULID for its life.
"""

from __future__ import annotations

import random
import time
import uuid
from functools import lru_cache

__all__ = ["ObjectIds", "child_ulid", "new_ulid", "node_uuid", "ulid_ms"]

_CROCKFORD = "0123456789ABCDEFGHJKMNPQRSTVWXYZ"
_NAMESPACE = uuid.UUID("6f1e2c1a-9b7d-5e8c-a3f4-2d1b0c9e8f7a")  # uavfuse's uuid5 namespace (fixed)


# random bits of ULIDs: a Mersenne Twister seeded from os.urandom (ULIDs need to be unique, not secret;
# os.urandom per ULID cost more than the rest of a report)
_rand = random.Random().getrandbits
_PAIRS = [a + b for a in _CROCKFORD for b in _CROCKFORD]  # 10 bits -> two characters


def _b32_80(v: int) -> str:
    """80 bits as 16 Crockford base-32 characters (eight table look-ups; base64's b32 is pure Python)."""
    p = _PAIRS
    return (p[(v >> 70) & 1023] + p[(v >> 60) & 1023] + p[(v >> 50) & 1023] + p[(v >> 40) & 1023]
            + p[(v >> 30) & 1023] + p[(v >> 20) & 1023] + p[(v >> 10) & 1023] + p[v & 1023])


@lru_cache(maxsize=4)
def _time_chars(ms: int) -> str:
    v = ms & ((1 << 48) - 1)
    return "".join(_CROCKFORD[(v >> (5 * i)) & 31] for i in range(9, -1, -1))


def new_ulid(ms: int | None = None, rand80: int | None = None) -> str:
    """A ULID for time ``ms`` (ms since the epoch; default now) with 80 random bits (``rand80``: given)."""
    ms = time.time_ns() // 1_000_000 if ms is None else ms
    r = _rand(80) if rand80 is None else rand80 & ((1 << 80) - 1)
    return _time_chars(ms) + _b32_80(r)


def ulid_ms(ulid: str) -> int:
    """The millisecond timestamp in a ULID."""
    v = 0
    for ch in ulid.upper():
        v = (v << 5) | _CROCKFORD.index(ch)
    return v >> 80


@lru_cache(maxsize=4096)
def node_uuid(site: str, role: str = "fusion") -> str:
    """The stable SAPIENT node id of this site's ``role`` (uuid5 of ``uavfuse/<site>/<role>``)."""
    return str(uuid.uuid5(_NAMESPACE, f"uavfuse/{site}/{role}"))


@lru_cache(maxsize=8192)
def child_ulid(object_ulid: str, part: str) -> str:
    """A ULID derived from another and a name (a sensor's share of a fused object): same time, hashed rest."""
    import hashlib

    raw = hashlib.blake2b(f"{object_ulid}/{part}".encode(), digest_size=10).digest()
    return object_ulid[:10] + _b32_80(int.from_bytes(raw, "big"))


class ObjectIds:
    """Track id -> object ULID, stable across a track's updates; forgotten when the track is lost.

    The ULID's time part is the track's first report, its random part is drawn once.
    ``capacity`` bounds memory if ``forget`` is never called (oldest dropped first).
    """

    def __init__(self, capacity: int = 65536):
        self._ids: dict[int, str] = {}
        self.capacity = capacity

    def get(self, track_id: int, stamp_ns: int) -> str:
        oid = self._ids.get(track_id)
        if oid is None:
            if len(self._ids) >= self.capacity:
                self._ids.pop(next(iter(self._ids)))
            oid = self._ids[track_id] = new_ulid(stamp_ns // 1_000_000)
        return oid

    def known(self, track_id: int) -> str | None:
        return self._ids.get(track_id)

    def forget(self, track_id: int) -> None:
        self._ids.pop(track_id, None)

    def __len__(self) -> int:
        return len(self._ids)
