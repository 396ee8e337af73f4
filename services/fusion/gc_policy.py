"""The fusion process's cyclic garbage collector, paced so that no full collection lands in a step.

A full (generation 2) collection walks every container object the process holds. After
start-up that is ~85 k objects (numpy, scipy, pydantic, zenoh, the site's models) and costs
about 50 ms of CPU on the 2-core reference machine; Python starts one whenever enough new
objects have survived, i.e. inside whatever fusion step is running then: a 50 ms tail in
a step whose median is ~10 ms. :class:`GcPacer`:

* :meth:`GcPacer.settle` (once, after start-up): one full collection, then ``gc.freeze()``
  moves everything alive into the permanent generation, which no collection walks again;
* the young generations keep Python's own thresholds (``threshold0`` allocations, each
  collection a fraction of a millisecond); automatic full collections are switched off
  (``threshold2`` = :data:`NO_AUTOMATIC_FULL`);
* :meth:`GcPacer.idle` (the service loop, between steps): a full collection of what is not
  frozen, at most every ``full_every_s`` seconds, so cyclic garbage is still freed; its
  cost is the live state only (tracks, windows, history rows), booked in ``full_ms_max``.

Process-wide (the ``gc`` module's state); :meth:`GcPacer.restore` puts Python's defaults back.
"""

from __future__ import annotations

import gc
import time

__all__ = ["FULL_EVERY_S", "NO_AUTOMATIC_FULL", "GcPacer"]

FULL_EVERY_S = 10.0            # a full collection of the live state at most this often, seconds
NO_AUTOMATIC_FULL = 1 << 30    # threshold2: young collections between automatic full ones (never, in practice)


class GcPacer:
    """Start-up freeze, young-generation collections only inside steps, full ones at idle.

    Parameters
    ----------
    full_every_s : seconds between the full collections :meth:`idle` runs.
    threshold0, threshold1 : the young generations' thresholds (Python's defaults: 700, 10).
    clock : monotonic seconds (a seam for tests).
    """

    def __init__(self, full_every_s: float = FULL_EVERY_S, threshold0: int = 700, threshold1: int = 10,
                 clock=time.monotonic):
        self.full_every_s = float(full_every_s)
        self.thresholds = (int(threshold0), int(threshold1), NO_AUTOMATIC_FULL)
        self._clock = clock
        self._saved = gc.get_threshold()
        self._last_full_s = clock()
        self.frozen = 0          # objects moved to the permanent generation by settle()
        self.full_runs = 0       # full collections run by idle()
        self.full_ms_max = 0.0   # longest of them, ms (thread CPU time)
        self.collected = 0       # unreachable objects they freed

    def settle(self) -> int:
        """Collect, freeze what is alive and set the thresholds; returns the objects frozen."""
        gc.collect()
        gc.freeze()
        gc.set_threshold(*self.thresholds)
        self.frozen = gc.get_freeze_count()
        self._last_full_s = self._clock()
        return self.frozen

    def idle(self) -> bool:
        """Run a full collection if ``full_every_s`` has passed since the last; True if it ran."""
        now = self._clock()
        if now - self._last_full_s < self.full_every_s:
            return False
        c = time.thread_time()
        self.collected += gc.collect()
        self.full_ms_max = max(self.full_ms_max, (time.thread_time() - c) * 1e3)
        self.full_runs += 1
        self._last_full_s = self._clock()
        return True

    def restore(self) -> None:
        """Python's thresholds as they were; frozen objects go back to the oldest generation."""
        gc.set_threshold(*self._saved)
        gc.unfreeze()

    def as_status(self) -> dict:
        """The collector's books for the service status."""
        return {"frozen": self.frozen, "full_runs": self.full_runs, "full_ms_max": round(self.full_ms_max, 3),
                "collected": self.collected, "counts": list(gc.get_count())}
