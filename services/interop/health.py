"""The site's health as a SAPIENT system state, from the fusion service's status (poller thread).

``SYSTEM_OK`` when fusion answers and every sensor is online; ``SYSTEM_WARNING`` when some
sensor is offline or stale (each named in a fault line); ``SYSTEM_ERROR`` when fusion does
not answer its status query, or no sensor is online. Polled every ``period_s`` on a thread of
its own, so a slow query never holds up the bridge's reports.
"""

from __future__ import annotations

import json
import threading

from common import keys

__all__ = ["HealthPoller", "site_health"]


def site_health(status: dict | None, sensor_ids: list[str]) -> tuple[str, list[str]]:
    """(``OK``/``WARNING``/``ERROR``, fault lines) from a fusion status reply (None: no reply)."""
    if status is None:
        return "ERROR", ["fusion service not answering its status query"]
    offline, stale = status.get("sensors_offline", []), status.get("sensors_stale", [])
    online = status.get("sensors_online", [])
    faults = [f"{s} offline" for s in offline] + [f"{s} stale (token up, nothing sent)" for s in stale]
    never = [s for s in sensor_ids if s not in online and s not in offline and s not in stale]
    faults += [f"{s} not seen" for s in never]
    if not online:
        return "ERROR", faults or ["no sensor online"]
    return ("WARNING" if faults else "OK"), faults


class HealthPoller:
    """Queries ``fusion/status`` every ``period_s``; :meth:`snapshot` gives the latest (state, faults)."""

    def __init__(self, bus, site, period_s: float, stop: threading.Event):
        self.bus, self.site, self.period_s, self.stop = bus, site, period_s, stop
        self._key = keys.fusion(site.site.name, "status")
        self._ids = [c.id for c in site.cameras] + [r.id for r in site.all_radars]
        self._snap: tuple[str, list[str]] = ("ERROR", ["starting"])
        self._thread = threading.Thread(target=self._run, name="sapient-health", daemon=True)

    def start(self) -> HealthPoller:
        self._thread.start()
        return self

    def snapshot(self) -> tuple[str, list[str]]:
        return self._snap

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                replies = self.bus.query(self._key, timeout_s=min(2.0, self.period_s))
                status = json.loads(replies[0].payload) if replies else None
            except Exception:  # noqa: BLE001 -- a bad reply or a closing session is "no status"
                status = None
            self._snap = site_health(status, self._ids)
            self.stop.wait(self.period_s)
