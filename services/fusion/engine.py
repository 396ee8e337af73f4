"""The fusion engine: detections in, tracks and alerts out. Pure (no Zenoh, no clock).

Wiring in one place (:func:`build_engine`): the site's sensor models, the time aligner,
the decision rule with its weight tables, the tracker and the alert policy. The caller
(the service, a test, a benchmark) feeds decoded messages with :meth:`admit_camera` /
:meth:`admit_radar`, tells it which sensors are online with :meth:`set_online`, and calls
:meth:`step` with the current capture-time clock; everything it returns is a wire
message ready to encode.

Admission checks (reason strings double as reject-counter labels): ``unknown_sensor``
(sensor id not in the site config), ``rooftop_mismatch`` (message rooftop differs from
the config), ``site_mismatch``, ``future_stamp`` (stamp more than ``max_future_s``
ahead of arrival), ``late`` (stamp before the last released window: counted per sensor
and kept in the books, not fused), ``clock_ahead``, ``duplicate`` (the sensor's
``(stamp_ns, seq)`` was let through before: a retransmission or a replay,
:class:`services.fusion.replay_guard.ReplayGuard`; counted per sensor in ``duplicates``). Clock skew per sensor is the smoothed
arrival - stamp difference; a sensor is flagged when it lies outside
``[-CLOCK_AHEAD_S, late_allowance_s]``. A message stamped more than ``CLOCK_AHEAD_S`` after its
arrival is refused (``clock_ahead``; delay can only make a stamp look older, so this is a
sensor clock running ahead) and that sensor is no longer waited for, since its
positions would be fused at the wrong time; one stamping behind is refused as ``late``
by the time alignment. The time alignment learns each sensor's arrival delay from the
messages' ``arrival_ns - stamp_ns`` and closes a window once every expected sensor has
delivered or is late by its own delay quantile (:mod:`services.fusion.alignment`); offline
and stale sensors are never waited for.

Admission only checks and books a message (the decoded message itself is buffered); the
pixel -> ray conversion runs at release, vectorised per camera over the window
(:func:`camera_observations_many`). A sensor sending faster than its configured rate
(``fps`` / ``dwell_rate_hz``) keeps per window only what that rate allows, the newest, and
the rest is counted ``over_rate`` (:class:`TimeAligner`), so an overloaded input cannot
make fusion fall behind without bound. ``seq_gaps`` counts, per sensor, messages missing
from its sequence numbers (lost on the way, or never sent: dwells a radar agent skipped).
A released message that cannot be turned into observations is counted in
``rejected["processing"]`` and the rest of its window is fused.

Sensor health: *offline* is a liveliness token gone (or, without liveliness, quiet for
``offline_after_s``); *stale* (:meth:`FusionEngine.stale`) is a token still up while the
sensor sent nothing for ``stale_after_periods`` of its configured period (at least
``offline_after_s``, the quiet time that marks a sensor without liveliness offline), counted from its last message or from when its token came up. Both
count as unavailable in alerts' ``degraded`` (sensors that should have seen the object).

Zones (``[[zones]]``, :class:`services.fusion.zone_events.ZoneMonitor`): after each window
the confirmed tracks are checked against every zone before the track alerts are made (so
they carry ``zones`` and severity), then the zone events, then due re-notifications of
unacknowledged critical alerts (``escalate``); a dropped track's visits end with
``zone_exit`` before its ``lost``. :meth:`FusionEngine.acknowledge` stops a re-notification.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from common.config import SiteConfig
from common.messages import CameraDetections, RadarDetections, TrackList
from services.fusion.alert_where import AlertWhere
from services.fusion.alerting import AlertPolicy, fused_track
from services.fusion.alignment import TimeAligner, max_per_window
from services.fusion.classification import SensorFusion, load_weight_table
from services.fusion.observations import (
    SensorSuite,
    camera_observations_many,
    radar_observations_many,
)
from services.fusion.replay_guard import ReplayGuard
from services.fusion.tracker import StepResult, Tracker, TrackerParams
from services.fusion.zone_events import ZoneMonitor

__all__ = ["EngineOutput", "FusionEngine", "Rejected", "build_engine"]


DEFAULT_PARAMS = TrackerParams()
CLOCK_AHEAD_S = 0.1  # stamps this far ahead of arrival (smoothed) mean a wrong sensor clock

class Rejected(ValueError):
    """A message the engine refuses; ``reason`` is the counter label."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass
class EngineOutput:
    """Result of one :meth:`FusionEngine.step`."""

    alerts: list = field(default_factory=list)        # list[Alert], in id order
    tracks: TrackList | None = None                   # after the newest window, if any
    windows: int = 0
    steps: list[StepResult] = field(default_factory=list)


class FusionEngine:
    """Time alignment + data-level association + tracking + decision fusion + alerts."""

    def __init__(self, site: SiteConfig, fusion: SensorFusion, params: TrackerParams = DEFAULT_PARAMS,
                 first_alert_id: int = 1, first_track_id: int = 1):
        self.site = site
        self.settings = site.fusion
        self.suite = SensorSuite(site)
        w_s = self.settings.time_window_s
        caps = {**{c.id: max_per_window(c.fps, w_s) for c in site.cameras},
                **{r.id: max_per_window(r.dwell_rate_hz, w_s) for r in site.all_radars}}
        periods = {**{c.id: 1.0 / c.fps for c in site.cameras},
                   **{r.id: 1.0 / r.dwell_rate_hz for r in site.all_radars}}
        self.aligner = TimeAligner(w_s, self.settings.late_allowance_s, caps, nominal_period_s=periods,
                                   groups=dict(self.suite.kind_of))
        self.tracker = Tracker(self.suite, self.settings, fusion, params, first_track_id)
        self.policy = AlertPolicy(site.site.name, self.settings, self.suite, first_alert_id, AlertWhere(site))
        self.zones = ZoneMonitor(site)
        self.presence: dict[str, bool] = {}           # from liveliness; absent = not reported
        self.online_since_ns: dict[str, int] = {}     # when each token last came up (service clock)
        k, floor_s = self.settings.stale_after_periods, self.settings.offline_after_s
        self.stale_after_ns = {**{c.id: max(floor_s, k / c.fps) * 1e9 for c in site.cameras},
                               **{r.id: max(floor_s, k / r.dwell_rate_hz) * 1e9 for r in site.all_radars}}
        self.last_arrival_ns: dict[str, int] = {}
        self.skew_s: dict[str, float] = {}
        self.clock_ahead: set[str] = set()          # refused until their clock agrees again
        self.rejected = Counter()
        self.alerts_out = Counter()
        self.detections_in = Counter()
        self._site_name, self._kind_of, self._rooftop_of = site.site.name, self.suite.kind_of, self.suite.rooftop_of
        self._max_future_ns = self.settings.max_future_s * 1e9
        self.seq_gaps = Counter()                   # sensor_id -> messages missing from its seq
        self._last_seq: dict[str, int] = {}
        self.replays = ReplayGuard()                 # refuses a (sensor, stamp_ns, seq) seen before
        self._is_duplicate = self.replays.is_duplicate
        self._maintained_ns = 0

    # -- input ---------------------------------------------------------------------------
    def _admit(self, sensor_id: str, kind: str, msg, arrival_ns: int) -> bool:
        """Check a decoded message against the site and the sensor's clock, then book it."""
        if msg.site != self._site_name:
            raise Rejected("site_mismatch", f"{msg.site!r} is not {self._site_name!r}")
        if self._kind_of.get(sensor_id) != kind:
            raise Rejected("unknown_sensor", f"{kind} {sensor_id!r} is not in the site config")
        if self._rooftop_of[sensor_id] != msg.rooftop:
            raise Rejected("rooftop_mismatch", f"{sensor_id!r} belongs to {self._rooftop_of[sensor_id]!r}")
        stamp_ns, seq = msg.stamp_ns, msg.seq
        if stamp_ns - arrival_ns > self._max_future_ns:
            raise Rejected("future_stamp", f"{(stamp_ns - arrival_ns) * 1e-9:.3f} s ahead")
        if self._is_duplicate(sensor_id, stamp_ns, seq):  # before its seq, skew or arrival is booked
            raise Rejected("duplicate", f"{sensor_id} seq {seq} stamp {stamp_ns} seen before")
        last = self._last_seq.get(sensor_id)
        if last is not None and seq > last + 1:
            self.seq_gaps[sensor_id] += seq - last - 1
        self._last_seq[sensor_id] = seq  # lower than the last: the agent restarted
        self.last_arrival_ns[sensor_id] = arrival_ns
        skew = (arrival_ns - stamp_ns) * 1e-9
        old = self.skew_s.get(sensor_id)
        self.skew_s[sensor_id] = skew if old is None else 0.9 * old + 0.1 * skew
        self.detections_in[sensor_id] += len(msg.detections)
        if skew < -CLOCK_AHEAD_S:  # transport delay only ever adds: this clock is ahead
            self.clock_ahead.add(sensor_id)
            raise Rejected("clock_ahead", f"{sensor_id} stamped {-skew:.3f} s ahead of arrival")
        if self.clock_ahead:
            self.clock_ahead.discard(sensor_id)
        if not self.aligner.add(sensor_id, stamp_ns, (kind, msg), arrival_ns):
            self.rejected["late"] += 1
            return False
        return True

    def admit_camera(self, msg: CameraDetections, arrival_ns: int) -> bool:
        """Book a camera message (model or codec view); raises :class:`Rejected`; False if it was late."""
        return self._admit(msg.camera_id, "camera", msg, arrival_ns)

    def admit_radar(self, msg: RadarDetections, arrival_ns: int) -> bool:
        """Book a radar message (model or codec view); raises :class:`Rejected`; False if it was late."""
        return self._admit(msg.radar_id, "radar", msg, arrival_ns)

    def set_online(self, sensor_id: str, alive: bool, now_ns: int | None = None) -> None:
        """Liveliness: an offline sensor is no longer expected and marks tracks degraded.

        ``now_ns`` (the caller's clock) starts the stale clock of a sensor whose token came up.
        """
        self.presence[sensor_id] = alive
        if alive and now_ns is not None:
            self.online_since_ns[sensor_id] = now_ns

    # -- sensor status -------------------------------------------------------------------
    def offline(self, now_ns: int) -> set[str]:
        """Sensors whose liveliness token went away, or (without liveliness) gone quiet."""
        out = set()
        quiet_ns = self.settings.offline_after_s * 1e9
        for s in self.suite.kind_of:
            alive = self.presence.get(s)
            if alive is False or alive is None and s in self.last_arrival_ns and now_ns - self.last_arrival_ns[s] > quiet_ns:
                out.add(s)
        return out

    def stale(self, now_ns: int) -> set[str]:
        """Sensors whose token is up but that sent nothing for their ``stale_after_ns``."""
        out = set()
        last, since = self.last_arrival_ns, self.online_since_ns
        for s, alive in self.presence.items():
            after_ns = self.stale_after_ns.get(s)
            if alive and after_ns is not None:
                t = max(last.get(s, 0), since.get(s, 0))
                if t and now_ns - t > after_ns:
                    out.add(s)
        return out

    def expected(self, now_ns: int) -> set[str]:
        """Sensors a window may wait for: online and heard from within ``offline_after_s``, or
        with a token up that recently and not heard from yet (its first message is on its way:
        at start-up, or a shard's new sensors); the step also leaves out the stale ones, and
        the aligner waits for each only as long as its learned arrival delay says it can still come."""
        quiet_ns = self.settings.offline_after_s * 1e9
        out = {s for s, t in self.last_arrival_ns.items()
               if self.presence.get(s, True) and now_ns - t <= quiet_ns and s not in self.clock_ahead}
        for s, t in self.online_since_ns.items():
            if s not in self.last_arrival_ns and self.presence.get(s) and now_ns - t <= quiet_ns:
                out.add(s)
        return out

    def skewed(self) -> dict[str, float]:
        lo, hi = -CLOCK_AHEAD_S, self.settings.late_allowance_s
        return {s: v for s, v in self.skew_s.items() if not lo <= v <= hi}

    # -- processing ----------------------------------------------------------------------
    def step(self, now_ns: int) -> EngineOutput:
        """Fuse every window that is ready at ``now_ns`` (capture-time clock, ns)."""
        out = EngineOutput()
        offline = self.offline(now_ns) | self.stale(now_ns)  # unavailable: in alerts' degraded
        for w in self.aligner.release(now_ns, self.expected(now_ns) - offline):  # never wait for those
            cams, rads, reporting = self._observations(w.items)
            t_ref = max((o.stamp_ns for o in [*cams, *rads]), default=w.end_ns)
            res = self.tracker.step(cams, rads, t_ref, reporting)
            out.steps.append(res)
            updated = {t.track_id for t in self.tracker.tracks if t.last_update_ns >= w.start_ns}
            _, removed = self.tracker.maintain(w.end_ns, self.aligner.period_ns)
            self._maintained_ns = max(self._maintained_ns, w.end_ns)
            zone_events = self.zones.evaluate(self.tracker.tracks, t_ref) if self.zones else []
            out.alerts += self.policy.on_window(self.tracker.tracks, updated, offline, now_ns)
            if self.zones:
                out.alerts += self._zone_alerts(zone_events, t_ref, offline, now_ns)
            out.alerts += self._removed_alerts(removed, offline, now_ns)
            out.windows += 1
        # with nothing arriving, capture time still passes: drop tracks nobody sees any more
        quiet_ns = now_ns - self.aligner.allowance_ns
        if not out.windows and quiet_ns > self._maintained_ns and self.aligner.pending() == 0:
            _, removed = self.tracker.maintain(quiet_ns, self.aligner.period_ns)
            self._maintained_ns = quiet_ns
            out.alerts += self._removed_alerts(removed, offline, now_ns)
        if out.windows:
            out.tracks = self.track_list(now_ns)
        for a in out.alerts:
            self.alerts_out[a.event] += 1
        return out

    def _zone_alerts(self, events, stamp_ns: int, offline: set[str], now_ns: int) -> list:
        """Zone events, then the re-notifications due at capture time ``stamp_ns`` (a track's alerts among them
        share its fields: nothing changes the track in between)."""
        shared: dict = {}
        out = self.policy.zone_alerts(events, offline, now_ns,
                                      lambda aid, ev: self.zones.register_critical(aid, ev, stamp_ns), shared)
        due = self.zones.due_escalations(stamp_ns)
        if due:
            by_id = {t.track_id: t for t in self.tracker.tracks}
            out += [self.policy.escalation_alert(by_id[esc.track_id], esc, offline, now_ns, shared)
                    for esc in due if esc.track_id in by_id]
        return out

    def _removed_alerts(self, removed, offline: set[str], now_ns: int) -> list:
        exits = self.policy.zone_alerts(self.zones.on_removed(removed), offline, now_ns) if self.zones else []
        return exits + self.policy.on_removed(removed, offline, now_ns)

    def acknowledge(self, alert_id: int) -> bool:
        """An operator acknowledged ``alert_id``: no more re-notifications of it (whether any were due)."""
        return self.zones.acknowledge(alert_id)

    def _observations(self, items) -> tuple[list, list, set[str]]:
        """A released window's messages -> (camera obs, radar obs, sensors reporting).

        Each kind is converted in one batch (:func:`camera_observations_many`,
        :func:`radar_observations_many`); if a batch fails, its messages are converted one
        by one so that only the unusable ones are lost (counted ``processing``).
        """
        cam_msgs, rad_msgs, reporting = [], [], set()
        for _, sensor_id, (kind, msg) in items:
            reporting.add(sensor_id)
            (cam_msgs if kind == "camera" else rad_msgs).append(msg)
        cams = self._convert(camera_observations_many, cam_msgs, self.suite)
        rads = self._convert(radar_observations_many, rad_msgs)
        return cams, rads, reporting

    def _convert(self, convert, msgs: list, *args) -> list:
        """``convert(msgs, *args)``, or message by message when the batch fails."""
        try:
            return convert(msgs, *args)
        except Exception:  # noqa: BLE001 -- find the message at fault, keep the rest
            out = []
            for m in msgs:
                try:
                    out += convert([m], *args)
                except Exception:  # noqa: BLE001 -- one unusable message must not cost the window
                    self.rejected["processing"] += 1
            return out

    def track_list(self, stamp_ns: int) -> TrackList:
        w = self.policy.window_ns
        return TrackList(site=self.site.site.name, stamp_ns=max(int(stamp_ns), 0),
                         tracks=[fused_track(t, self.settings.rule, w) for t in self.tracker.tracks])


def build_engine(site: SiteConfig, site_dir: str | Path | None = None, first_alert_id: int = 1,
                 params: TrackerParams = DEFAULT_PARAMS, first_track_id: int = 1) -> FusionEngine:
    """Wire an engine from the site config (weight tables resolved against ``site_dir``)."""
    s = site.fusion
    recall = load_weight_table(s.recall_table, "recall", site_dir) if s.recall_table else None
    precision = load_weight_table(s.precision_table, "precision", site_dir) if s.precision_table else None
    return FusionEngine(site, SensorFusion(s.rule, recall, precision), params, first_alert_id=first_alert_id,
                        first_track_id=first_track_id)
