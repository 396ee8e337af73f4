"""Re-notification of unacknowledged critical zone alerts, and its resumption after a fusion restart.

:class:`Escalations` holds the open ones (:class:`Escalation`, keyed by the critical alert's
id): each re-notifies every ``period_ns`` of capture time until acknowledged, its track
leaves the zone or is dropped, or ``left`` reaches 0 (the rule's ``renotify_s`` and
``max_renotify``). Pure: :class:`services.fusion.zone_events.ZoneMonitor` drives it.

**After a restart** (:meth:`Escalations.resume`): the history
(:meth:`services.fusion.history.AlertHistory.open_escalations`) lists the critical alerts no
one acknowledged, with the re-notifications already sent. Each one whose zone and rule are
still in the site file, with re-notifications left, and whose last notification is at most
one period plus ``RESUME_GRACE_S`` old, is resumed: its count and next due time carry on
from the history. The restarted tracker has new track ids, so a resumed escalation waits
(``track_id`` None, never due) for the first confirmed track inside its zone that its rule
matches; that track takes it over and its visit counts as announced (no second critical
alert for the same intrusion). One that no track takes within a period (at least
``BIND_GRACE_S``) of fusion's first window ends, as an exit would have ended it. An
acknowledgement stands across restarts (the history holds it; an acknowledged alert is
never resumed).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BIND_GRACE_S", "RESUME_GRACE_S", "Escalation", "Escalations"]

RESUME_GRACE_S = 60.0  # a restart longer than one period plus this ends the visit: nothing resumed
BIND_GRACE_S = 10.0    # a resumed escalation waits at least this long for a track (tracks confirm in ~1-3 s)


@dataclass
class Escalation:
    """A critical alert waiting for acknowledgement (``track_id`` None: resumed, waiting for a track)."""

    alert_id: int
    track_id: int | None
    zone: str
    rule: str | None
    period_ns: int
    left: int
    next_ns: int
    count: int = 0
    bind_by_ns: int | None = None  # resumed: dropped if no track took it by then (set at the first window)


class Escalations:
    """Open escalations by alert id; ``zones`` are the site's :class:`ZoneConfig` s (for resuming)."""

    def __init__(self, zones: list):
        self.rules = {(z.name, r.name): r for z in zones for r in z.rules}
        self.open: dict[int, Escalation] = {}

    def register(self, alert_id: int, track_id: int, zone: str, rule: str | None, renotify_s: float,
                 max_renotify: int, stamp_ns: int) -> None:
        if renotify_s > 0 and max_renotify > 0:
            period = int(renotify_s * 1e9)
            self.open[alert_id] = Escalation(alert_id, track_id, zone, rule, period, max_renotify, stamp_ns + period)

    def cancel(self, track_id: int, zone: str) -> None:
        for aid in [a for a, e in self.open.items() if e.track_id == track_id and e.zone == zone]:
            del self.open[aid]

    def drop_tracks(self, track_ids) -> None:
        for aid in [a for a, e in self.open.items() if e.track_id in track_ids]:
            del self.open[aid]

    def acknowledge(self, alert_id: int) -> bool:
        return self.open.pop(alert_id, None) is not None

    def due(self, stamp_ns: int) -> list[Escalation]:
        """Those due at capture time ``stamp_ns`` (counted); a resumed one waiting for a track is never due."""
        out = []
        for aid, esc in list(self.open.items()):
            if esc.track_id is not None and stamp_ns >= esc.next_ns:
                esc.count += 1
                esc.left -= 1
                esc.next_ns = stamp_ns + esc.period_ns
                out.append(esc)
                if esc.left <= 0:
                    del self.open[aid]
        return out

    # -- across a restart ------------------------------------------------------------------
    def resume(self, rows: list[dict], now_ns: int) -> list[int]:
        """Resume the history's open escalations (``{"alert_id", "zone", "rule", "stamp_ns", "count",
        "last_ns"}``, see the module docstring); the ids resumed."""
        out = []
        for row in rows:
            rule = self.rules.get((row["zone"], row["rule"]))
            if rule is None or rule.severity != "critical" or rule.renotify_s <= 0:
                continue
            period = int(rule.renotify_s * 1e9)
            left = rule.max_renotify - int(row["count"])
            if left <= 0 or now_ns - row["last_ns"] > period + RESUME_GRACE_S * 1e9:
                continue
            self.open[row["alert_id"]] = Escalation(row["alert_id"], None, row["zone"], row["rule"], period, left,
                                                    row["last_ns"] + period, int(row["count"]))
            out.append(row["alert_id"])
        return out

    def waiting(self, stamp_ns: int) -> list[Escalation]:
        """Resumed escalations still without a track at ``stamp_ns``; those past their wait are dropped."""
        out = []
        for aid, esc in list(self.open.items()):
            if esc.track_id is not None:
                continue
            if esc.bind_by_ns is None:
                esc.bind_by_ns = stamp_ns + max(esc.period_ns, int(BIND_GRACE_S * 1e9))
            if stamp_ns >= esc.bind_by_ns:
                del self.open[aid]
            else:
                out.append(esc)
        return out

    def bind(self, esc: Escalation, track_id: int, stamp_ns: int) -> None:
        """``track_id`` takes over a resumed escalation (not due before its stored next time)."""
        esc.track_id, esc.bind_by_ns = track_id, None
        esc.next_ns = max(esc.next_ns, stamp_ns)
