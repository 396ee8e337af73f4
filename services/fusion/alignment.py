"""Time alignment: buffer measurements per sensor and release them in capture-time windows.

Windows are fixed slices ``[k * window, (k + 1) * window)`` of capture time (ns since the
epoch). A window is released as soon as no *expected* sensor can still add to it: each
has delivered a message stamped at or after the window's end, or its next message
(newest stamp plus 0.75 of its measured frame period) would fall after the end. With every
sensor reporting, fusion therefore waits only for the window's own last message, not for
a whole sensor period or the allowance. Otherwise the window is released when the clock
passes its end plus the late allowance (a sensor that went quiet cannot hold fusion back). A message stamped
before the end of the last released window is *late*: it is counted per sensor and
returned to the caller, never silently dropped from the books.

The clock passed to :meth:`TimeAligner.release` is the capture-time clock (the service
passes wall time; tests and benchmarks pass simulated time). Pure Python; no I/O.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

__all__ = ["TimeAligner", "Window"]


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
    """

    def __init__(self, window_s: float, late_allowance_s: float):
        self.window_ns = max(1, round(window_s * 1e9))
        self.allowance_ns = round(late_allowance_s * 1e9)
        self._buffers: dict[int, list] = {}          # window index -> items
        self.high_water_ns: dict[str, int] = {}      # newest stamp per sensor
        self.period_ns: dict[str, float] = {}        # smoothed stamp spacing per sensor
        self.released_until_ns: int | None = None    # end of the last released window
        self.late = Counter()                        # sensor_id -> late messages
        self.accepted = Counter()                    # sensor_id -> buffered messages

    def _index(self, stamp_ns: int) -> int:
        return stamp_ns // self.window_ns

    def add(self, sensor_id: str, stamp_ns: int, payload) -> bool:
        """Buffer one measurement; returns False (and counts it) when it is late."""
        hw = self.high_water_ns.get(sensor_id)
        if hw is None or stamp_ns > hw:
            if hw is not None:
                gap = float(stamp_ns - hw)
                old = self.period_ns.get(sensor_id)
                self.period_ns[sensor_id] = gap if old is None else (0.8 * old + 0.2 * min(gap, 4 * old))
            self.high_water_ns[sensor_id] = stamp_ns
        if self.released_until_ns is not None and stamp_ns < self.released_until_ns:
            self.late[sensor_id] += 1
            return False
        self._buffers.setdefault(self._index(stamp_ns), []).append((stamp_ns, sensor_id, payload))
        self.accepted[sensor_id] += 1
        return True

    def _done_with(self, sensor_id: str, end_ns: int) -> bool:
        """True when the sensor cannot send anything more stamped before ``end_ns``."""
        hw = self.high_water_ns.get(sensor_id)
        if hw is None:
            return False
        period = self.period_ns.get(sensor_id)
        return hw >= end_ns or (period is not None and hw + 0.75 * period >= end_ns)

    def pending(self) -> int:
        return sum(len(v) for v in self._buffers.values())

    def release(self, now_ns: int, expected: set[str] | frozenset[str] = frozenset()) -> list[Window]:
        """Windows ready for fusion, oldest first.

        Parameters
        ----------
        now_ns : the capture-time clock now, ns.
        expected : sensors that are online and should report; a window closes early once
            each of them has been heard from at or after its end.
        """
        out: list[Window] = []
        for k in sorted(self._buffers):
            end = (k + 1) * self.window_ns
            all_in = bool(expected) and all(self._done_with(s, end) for s in expected)
            if not (all_in or now_ns >= end + self.allowance_ns):
                break
            items = sorted(self._buffers.pop(k), key=lambda it: it[0])
            out.append(Window(k * self.window_ns, end, items))
            self.released_until_ns = end
        if not self._buffers and now_ns - self.allowance_ns > (self.released_until_ns or 0):
            # nothing buffered: quiet time passes, later messages for it are late
            self.released_until_ns = (now_ns - self.allowance_ns) // self.window_ns * self.window_ns
        return out
