"""Time alignment: buffer measurements per sensor and release them in capture-time windows.

Windows are fixed slices ``[k * window, (k + 1) * window)`` of capture time (ns since the
epoch). A window is released as soon as no *expected* sensor can still add to it: each
has delivered a message stamped at or after the window's end, or its next message would
fall after the end (newest stamp plus the shortest of its last 256 stamp spacings less
``DELAY_MARGIN_NS`` once it has 3 of them, or plus 0.75 of its measured frame period where
that is longer or not yet known: a 1.5 Hz radar holds only the window its next dwell falls
in), or it is
*statistically late*: its next message is overdue by its own learned arrival delay
(:class:`~services.fusion.arrival_delays.ArrivalDelays`, fed with each message's
``arrival_ns - stamp_ns`` when :meth:`TimeAligner.add` is given the arrival): nothing
arrived by ``newest stamp + next gap + delay quantile + DELAY_MARGIN_NS``, where the next gap
is the high quantile of the sensor's own stamp spacing (learned the same way; until it is
known, ``PERIOD_SLACK`` x the smoothed period). With
every sensor reporting, fusion therefore waits only for the window's own last message, not
for a whole sensor period or the allowance; a sensor that falls silent holds a window back
only until its own delay quantile has passed, not the fixed allowance. The late allowance
stays the ceiling: a window is released when the clock passes its end plus the allowance
whatever the sensors did. Before a sensor has its own figures it has priors: its configured
period (``nominal_period_s``) until its second message gives a measured one, and the delay
quantile pooled over its group (its kind) until it has ``min_samples`` delays of its own; so
at start-up, or when a shard takes over sensors it never heard, windows need not wait the
allowance for each of them. Start-up itself waits: until every configured sensor has had one
configured period since the first arrival to send its first message, no window closes early
(a sensor not heard yet is not expected, and its first message would come late). A message stamped
before the end of the last released window is *late*: it is counted per sensor and
returned to the caller, never silently dropped from the books.

Overload is bounded per sensor: with ``max_per_window`` a sensor keeps at most that many
messages in any one window, the newest by stamp; every message beyond that (the one
pushed out, or a newcomer older than all it would push out) is counted in ``over_rate``
(:func:`max_per_window` derives the allowance from the sensor's configured rate). The books
balance: ``accepted == released + over_rate + pending()`` per sensor.

The clock passed to :meth:`TimeAligner.release` is the capture-time clock (the service
passes wall time; tests and benchmarks pass simulated time). Pure Python; no I/O.
"""

from __future__ import annotations

import bisect
from collections import Counter
from dataclasses import dataclass, field

from services.fusion.arrival_delays import ArrivalDelays

__all__ = ["DELAY_MARGIN_NS", "PERIOD_SLACK", "RATE_SLACK", "TimeAligner", "Window", "max_per_window"]

RATE_SLACK = 0.25  # a sensor may run this much faster than configured before it is over rate
PERIOD_SLACK = 1.0 + RATE_SLACK  # a next message is due this many measured periods after the newest stamp
DELAY_MARGIN_NS = 5_000_000  # beyond the delay quantile before a sensor counts as late (scheduling jitter)


def _stamp(item) -> int:
    return item[0]


def max_per_window(rate_hz: float, window_s: float) -> int:
    """Messages a sensor at ``rate_hz`` can put in one window of ``window_s`` seconds.

    ``floor(rate * window * (1 + RATE_SLACK)) + 1``: evenly spaced messages, one of them on
    the window's start, with ``RATE_SLACK`` of jitter and clock drift allowed.
    """
    return int(rate_hz * window_s * (1.0 + RATE_SLACK)) + 1


@dataclass
class Window:
    """Measurements whose capture stamps fall in ``[start_ns, end_ns)``, sorted by stamp."""

    start_ns: int
    end_ns: int
    items: list = field(default_factory=list)  # (stamp_ns, sensor_id, payload)


class TimeAligner:
    """Per-sensor buffers released in capture-time windows.

    Parameters
    ----------
    window_s : window length on capture time, seconds.
    late_allowance_s : how long past a window's end to wait for a silent sensor, seconds.
    max_per_window : sensor_id -> most messages kept per window (absent: no limit).
    delays : the learned arrival delays (default: p99 of each sensor's last 256, pooled by ``groups``).
    nominal_period_s : sensor_id -> its configured message period, seconds: the period until
        its own is measured (from its second message).
    groups : sensor_id -> group (its kind): a sensor's delays until it has its own (see
        :class:`~services.fusion.arrival_delays.ArrivalDelays`).
    """

    def __init__(self, window_s: float, late_allowance_s: float, max_per_window: dict[str, int] | None = None,
                 delays: ArrivalDelays | None = None, nominal_period_s: dict[str, float] | None = None,
                 groups: dict[str, str] | None = None):
        self.window_ns = max(1, round(window_s * 1e9))
        self.allowance_ns = round(late_allowance_s * 1e9)
        self.delays = delays if delays is not None else ArrivalDelays(groups=groups)
        self.nominal_period_ns = {s: p * 1e9 for s, p in (nominal_period_s or {}).items()}
        # start-up: no window closes early until every configured sensor has had one period to send
        # its first message (one not heard yet is not expected, so it would come late)
        self.warmup_ns = max(self.nominal_period_ns.values(), default=0.0)
        self.warm_at_ns: int | None = None           # first arrival + warmup_ns
        self.gaps = ArrivalDelays(quantile=self.delays.q, min_samples=self.delays.min_samples, low_quantile=0.0,
                                  low_min_samples=3)  # stamp spacing: its high quantile, and its shortest
        self.closed_early = Counter()                # sensor_id -> windows released without waiting for it (late)
        self.max_per_window = dict(max_per_window or {})
        self._buffers: dict[int, dict[str, list]] = {}  # window index -> sensor_id -> items
        self.high_water_ns: dict[str, int] = {}      # newest stamp per sensor
        self.period_ns: dict[str, float] = {}        # smoothed stamp spacing per sensor
        self.released_until_ns: int | None = None    # end of the last released window
        self.late = Counter()                        # sensor_id -> late messages
        self.accepted = Counter()                    # sensor_id -> buffered messages
        self.over_rate = Counter()                   # sensor_id -> messages beyond max_per_window
        self.released = Counter()                    # sensor_id -> messages handed out in windows
        self._pending = 0

    def add(self, sensor_id: str, stamp_ns: int, payload, arrival_ns: int | None = None) -> bool:
        """Buffer one measurement; returns False (and counts it) when it is late.

        True means booked: it is buffered, or counted ``over_rate`` (see the class docs).
        ``arrival_ns`` (the release clock when it arrived) feeds the sensor's learned delay and
        stamp gap: every message's but those beyond its rate (``over_rate``: a flood teaches
        nothing more and must cost as little as possible), a late one's too.
        """
        hw = self.high_water_ns.get(sensor_id)
        gap_ns = None
        if hw is None:
            self.high_water_ns[sensor_id] = stamp_ns
        elif stamp_ns > hw:
            gap_ns = stamp_ns - hw
            gap = float(gap_ns)
            old = self.period_ns.get(sensor_id)
            self.period_ns[sensor_id] = gap if old is None else (0.8 * old + 0.2 * min(gap, 4 * old))
            self.high_water_ns[sensor_id] = stamp_ns
        if self.warm_at_ns is None and arrival_ns is not None:
            self.warm_at_ns = arrival_ns + int(self.warmup_ns)
        released = self.released_until_ns
        if released is not None and stamp_ns < released:
            self.late[sensor_id] += 1
            if arrival_ns is not None:
                self._learn(sensor_id, arrival_ns - stamp_ns, gap_ns)
            return False
        self.accepted[sensor_id] += 1
        k = stamp_ns // self.window_ns
        by_sensor = self._buffers.get(k)
        if by_sensor is None:
            self._buffers[k] = {sensor_id: [(stamp_ns, sensor_id, payload)]}
            self._pending += 1
        else:
            slot = by_sensor.get(sensor_id)  # this sensor's items in the window, oldest first
            if slot is None:
                by_sensor[sensor_id] = [(stamp_ns, sensor_id, payload)]
                self._pending += 1
            else:
                cap = self.max_per_window.get(sensor_id)
                if cap is not None and len(slot) >= cap:  # full: keep the newest
                    self.over_rate[sensor_id] += 1
                    if stamp_ns > slot[0][0]:
                        del slot[0]
                        self._insert(slot, (stamp_ns, sensor_id, payload))
                    return True
                self._pending += 1
                self._insert(slot, (stamp_ns, sensor_id, payload))
        if arrival_ns is not None:
            self._learn(sensor_id, arrival_ns - stamp_ns, gap_ns)
        return True

    @staticmethod
    def _insert(slot: list, item: tuple) -> None:
        if not slot or item[0] >= slot[-1][0]:
            slot.append(item)
        else:
            bisect.insort(slot, item, key=_stamp)

    def _learn(self, sensor_id: str, delay_ns: int, gap_ns: int | None) -> None:
        self.delays.add(sensor_id, delay_ns)
        if gap_ns is not None:
            self.gaps.add(sensor_id, gap_ns)

    def _period(self, sensor_id: str) -> float | None:
        """The sensor's smoothed measured period (ns), else its configured one, else None."""
        return self.period_ns.get(sensor_id) or self.nominal_period_ns.get(sensor_id)

    def _done_with(self, sensor_id: str, end_ns: int) -> bool:
        """True when the sensor cannot send anything more stamped before ``end_ns``."""
        hw = self.high_water_ns.get(sensor_id)
        if hw is None:
            return False
        if hw >= end_ns:
            return True
        period = self._period(sensor_id)
        if period is None:
            return False
        shortest = self.gaps.low_ns(sensor_id)
        ahead = 0.75 * period if shortest is None else max(0.75 * period, shortest - DELAY_MARGIN_NS)
        return hw + ahead >= end_ns

    def _late(self, sensor_id: str, now_ns: int) -> bool:
        """True when the sensor's next message is overdue by its own delay quantile at ``now_ns``."""
        q = self.delays.quantile_ns(sensor_id)
        period = self._period(sensor_id)
        if q is None or period is None or sensor_id not in self.high_water_ns:
            return False
        gap = self.gaps.quantile_ns(sensor_id)
        if gap is None:
            gap = PERIOD_SLACK * period
        return now_ns > self.high_water_ns[sensor_id] + gap + q + DELAY_MARGIN_NS

    def pending(self) -> int:
        """Messages buffered and not yet released."""
        return self._pending

    def release(self, now_ns: int, expected: set[str] | frozenset[str] = frozenset()) -> list[Window]:
        """Windows ready for fusion, oldest first.

        Parameters
        ----------
        now_ns : the capture-time clock now, ns.
        expected : sensors that are online and should report; a window closes early once
            each of them is done with it or statistically late (see the module docs).
        """
        out: list[Window] = []
        if self.warm_at_ns is not None and now_ns < self.warm_at_ns:
            expected = frozenset()  # warming up: every window waits the allowance
        for k in sorted(self._buffers):
            end = (k + 1) * self.window_ns
            waited_out = now_ns >= end + self.allowance_ns
            if not waited_out:
                if not expected:
                    break
                late = [s for s in expected if not self._done_with(s, end)]
                if late and not all(self._late(s, now_ns) for s in late):
                    break
                for s in late:
                    self.closed_early[s] += 1
            items = [it for slot in self._buffers.pop(k).values() for it in slot]
            items.sort(key=lambda it: it[0])
            for _, sensor_id, _ in items:
                self.released[sensor_id] += 1
            self._pending -= len(items)
            out.append(Window(k * self.window_ns, end, items))
            self.released_until_ns = end
        if not self._buffers and now_ns - self.allowance_ns > (self.released_until_ns or 0):
            # nothing buffered: quiet time passes, later messages for it are late
            self.released_until_ns = (now_ns - self.allowance_ns) // self.window_ns * self.window_ns
        return out
