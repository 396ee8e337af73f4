"""Each sensor's arrival delay, learned: how long after its capture stamp a message arrives.

The delay of one message is ``arrival_ns - stamp_ns`` (the fusion host's clock at arrival
minus the sensor's capture stamp, ns: the agent's processing, the network and any clock
offset between the two). :class:`ArrivalDelays` keeps the last ``depth`` delays of each
sensor and their ``quantile`` (e.g. 0.99): booking a delay is O(1) (a slot in a ring), and the
quantile is recomputed (a sort of at most ``depth`` integers) only when asked for after
``refresh`` new delays, so a flood of messages costs no sort per message. With fewer than
``min_samples`` delays a sensor has no quantile yet (None): the caller falls back to its
fixed allowance. Late messages count too, so a sensor whose delays grow raises its own
quantile. The time alignment keeps a second one for each sensor's stamp spacing (ns
between consecutive newest stamps): the same order statistic of another per-sensor
quantity, with a low order statistic too (``low_quantile``: the shortest recent spacing, so a
window need not wait for a next stamp that cannot come before it closes). With ``groups``
(sensor -> group, e.g. its kind) a sensor without ``min_samples`` delays of its own yet gets
its group's quantile, pooled over every sensor of the group: at start-up, or when a shard
takes over sensors it never heard, their delays are those of their peers, not unknown.
Pure Python; no I/O.
"""

from __future__ import annotations

__all__ = ["ArrivalDelays"]


class ArrivalDelays:
    """Per-sensor arrival delays (ns) and their high quantile.

    Parameters
    ----------
    quantile : in (0, 1]; the order statistic reported by :meth:`quantile_ns`.
    depth : delays remembered per sensor (a ring).
    min_samples : delays needed before a sensor has a quantile.
    refresh : a sensor's quantile is recomputed every this many of its delays.
    low_quantile : in [0, 1], a second order statistic kept beside it (:meth:`low_ns`); None: none.
    low_min_samples : delays needed before a sensor has the low statistic (default ``min_samples``).
    groups : sensor_id -> group name; a sensor's quantile falls back to its group's (pooled) one.
    """

    def __init__(self, quantile: float = 0.99, depth: int = 256, min_samples: int = 10, refresh: int = 16,
                 low_quantile: float | None = None, low_min_samples: int | None = None,
                 groups: dict[str, str] | None = None):
        if not 0.0 < quantile <= 1.0:
            raise ValueError(f"quantile {quantile} is not in (0, 1]")
        if low_quantile is not None and not 0.0 <= low_quantile <= 1.0:
            raise ValueError(f"low_quantile {low_quantile} is not in [0, 1]")
        self.q = float(quantile)
        self.low_q = None if low_quantile is None else float(low_quantile)
        self._low: dict[str, int] = {}           # sensor -> the low order statistic, ns
        self.depth = max(1, int(depth))
        self.min_samples = max(1, int(min_samples))
        self.low_min_samples = self.min_samples if low_min_samples is None else max(1, int(low_min_samples))
        self.refresh = max(1, int(refresh))
        self._ring: dict[str, list[int]] = {}
        self._next: dict[str, int] = {}          # ring write position per sensor
        self._since: dict[str, int] = {}         # delays since the quantile was computed
        self._quantile: dict[str, int] = {}      # sensor -> delay quantile, ns
        self.groups = dict(groups or {})
        self._pool = ArrivalDelays(quantile, depth, min_samples, refresh) if self.groups else None

    def add(self, sensor_id: str, delay_ns: int) -> None:
        """Book one message's arrival delay (ns; negative for a clock ahead of the host's).

        O(1): a slot of the sensor's ring; the quantile is recomputed when next asked for.
        """
        ring = self._ring.get(sensor_id)
        if ring is None:
            ring = self._ring[sensor_id] = []
            self._next[sensor_id] = 0
            self._since[sensor_id] = 0
        if len(ring) < self.depth:
            ring.append(delay_ns)
        else:
            i = self._next[sensor_id]
            ring[i] = delay_ns
            self._next[sensor_id] = i + 1 if i + 1 < self.depth else 0
        self._since[sensor_id] += 1
        if self._pool is not None and (g := self.groups.get(sensor_id)) is not None:
            self._pool.add(g, delay_ns)

    def quantile_ns(self, sensor_id: str) -> int | None:
        """The sensor's delay quantile (ns); while it has fewer than ``min_samples``, its group's
        (None without a group or while the group has fewer too).

        Recomputed (one sort of the ring) when ``refresh`` delays arrived since the last time,
        or when the sensor has none yet.
        """
        q = self.own_quantile_ns(sensor_id)
        if q is None and self._pool is not None and (g := self.groups.get(sensor_id)) is not None:
            return self._pool.own_quantile_ns(g)
        return q

    def own_quantile_ns(self, sensor_id: str) -> int | None:
        """The sensor's quantile from its own delays alone (None while it has fewer than ``min_samples``)."""
        since = self._since.get(sensor_id, 0)
        if since and (since >= self.refresh or sensor_id not in self._quantile):
            ring = self._ring[sensor_id]
            n = len(ring)
            if n >= self.min_samples or (self.low_q is not None and n >= self.low_min_samples):
                s = sorted(ring)
                if n >= self.min_samples:
                    self._quantile[sensor_id] = int(s[min(n - 1, int(self.q * (n - 1) + 0.5))])
                    self._since[sensor_id] = 0
                if self.low_q is not None:
                    self._low[sensor_id] = int(s[int(self.low_q * (n - 1) + 0.5)])
        return self._quantile.get(sensor_id)

    def low_ns(self, sensor_id: str) -> int | None:
        """The sensor's ``low_quantile`` order statistic (ns), recomputed with :meth:`quantile_ns`;
        None while it has fewer than ``low_min_samples`` or without ``low_quantile``."""
        self.own_quantile_ns(sensor_id)
        return self._low.get(sensor_id)

    def quantiles_ns(self) -> dict[str, int]:
        """Every sensor's current quantile from its own delays (sensors without one left out)."""
        return {s: q for s in self._ring if (q := self.own_quantile_ns(s)) is not None}
