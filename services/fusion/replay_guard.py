"""Duplicates and replays: a sensor message seen before is refused (pure; no I/O).

A message is identified by its sensor, ``seq`` and capture ``stamp_ns``: an agent numbers its
messages and stamps each at capture, so the same pair twice is the same message again (a
retransmission, a second route, or a replay). An agent that restarts counts ``seq`` from 0
again but stamps at a later time, so its messages are new.

Per sensor the guard remembers the last ``depth`` pairs it was asked about (a set for the
lookup, a deque for the order they leave in): O(1) per message and bounded memory. Only the
site's own sensors reach it (unknown sensor ids are refused before), so an attacker cannot
grow it with made-up names. A replay older than the remembered pairs is older than the time
alignment's window too, and is refused there as ``late``.
"""

from __future__ import annotations

from collections import Counter, deque

__all__ = ["DEFAULT_DEPTH", "ReplayGuard"]

DEFAULT_DEPTH = 256  # pairs remembered per sensor: 8.5 s of a 30 fps camera, far past the late allowance


class ReplayGuard:
    """Remembers the recent ``(stamp_ns, seq)`` of each sensor; counts duplicates per sensor.

    Parameters
    ----------
    depth : pairs remembered per sensor.
    """

    def __init__(self, depth: int = DEFAULT_DEPTH):
        self.depth = int(depth)
        self.duplicates = Counter()  # sensor_id -> messages refused as seen before
        self._seen: dict[str, tuple[set, deque]] = {}

    def is_duplicate(self, sensor_id: str, stamp_ns: int, seq: int) -> bool:
        """True (and counted) when this sensor's ``(stamp_ns, seq)`` was checked here before;
        otherwise remembers it and returns False."""
        book = self._seen.get(sensor_id)
        if book is None:
            book = self._seen[sensor_id] = (set(), deque())
        seen, order = book
        key = (stamp_ns, seq)
        if key in seen:
            self.duplicates[sensor_id] += 1
            return True
        seen.add(key)
        order.append(key)
        if len(order) > self.depth:  # every key in order is in seen exactly once
            seen.remove(order.popleft())
        return False

    def remembered(self) -> int:
        """Pairs held over all sensors (at most ``depth`` per sensor)."""
        return sum(len(s) for s, _ in self._seen.values())
