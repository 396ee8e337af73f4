"""The console's Zenoh side: subscriptions handed to the asyncio loop, status polling, history.

Zenoh callbacks only tag a sample and push it into :class:`LoopQueue`, a bounded deque that
wakes the asyncio loop (``call_soon_threadsafe``) when it turns non-empty; when full, the
oldest item is dropped and counted. Camera snapshots (crops, about 1 Hz a camera) do not enter
that deque: each key has one slot holding its newest snapshot (a replaced one is counted), so a
burst of them never displaces alerts or track lists. Decoding, state updates and WebSocket
sends all run on the loop (:meth:`Bridge.pump`); snapshots go to the state's crop store there. Blocking Zenoh calls (status and history queries, the router
check) run on a poller thread or in ``asyncio.to_thread``, never on the loop.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections import deque

import msgpack

from common import keys
from common.codec import WireError, decode, fast_decoder
from common.logs import RejectCounter, kv
from common.messages import Alert, CameraSnapshot, TrackList
from services.ops.metrics import LatencyHistogram

__all__ = ["Bridge", "LoopQueue"]

log = logging.getLogger("uavfuse.console.bridge")
STATUS_EVERY_S = 1.0
LATENCY_BUCKETS_MS = (5, 10, 25, 50, 100, 250, 500, 1000)  # alert published -> handed to the pages
AGENT_STATUS_EVERY_S = 5.0


REPLAY_FIELDS = ("id", "label", "conf", "state", "t_ns", "sensors", "p", "v", "cov", "ray")


def _replay_record(rec: dict) -> dict:
    """A track record for the history map: what it draws (no per-class scores or belief)."""
    return {k: rec[k] for k in REPLAY_FIELDS if k in rec}


def _agent_rate_hz(status: dict) -> float | None:
    """An agent's output rate from its status: a camera's ``fps``, a radar's published dwells per second."""
    if status.get("fps") is not None:
        return status["fps"]
    if status.get("published") is not None and status.get("uptime_s"):
        return status["published"] / status["uptime_s"]
    return None


class LoopQueue:
    """Bounded hand-off from any thread to one asyncio loop (drop-oldest, counted), beside
    newest-only slots (:meth:`put_latest`: at most ``max_slots``, each replaced in place)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, capacity: int = 4096, max_slots: int = 256):
        self._loop, self.capacity, self.max_slots = loop, capacity, max_slots
        self._dq: deque = deque()
        self._latest: dict = {}  # slot -> its newest item, handed out after the deque's items
        self._lock = threading.Lock()
        self._ready = asyncio.Event()
        self.dropped = 0
        self.pushed = 0
        self.replaced = 0  # slot items replaced by a newer one before the loop took them
        self.slots_full = 0  # items refused: every slot taken by other keys

    def push(self, item) -> None:
        """From a Zenoh thread: enqueue, waking the loop when the queue was empty."""
        with self._lock:
            if len(self._dq) >= self.capacity:
                self._dq.popleft()
                self.dropped += 1
            self._dq.append(item)
            self.pushed += 1
            wake = len(self._dq) == 1
        if wake:
            self._wake()

    def put_latest(self, slot, item) -> None:
        """From a Zenoh thread: ``item`` becomes ``slot``'s newest (an unread one is replaced, counted);
        it never takes the deque's room."""
        with self._lock:
            self.pushed += 1
            if slot in self._latest:
                self.replaced += 1
            elif len(self._latest) >= self.max_slots:
                self.slots_full += 1
                return
            self._latest[slot] = item
            wake = len(self._latest) == 1
        if wake:
            self._wake()

    def _wake(self) -> None:
        try:
            self._loop.call_soon_threadsafe(self._ready.set)
        except RuntimeError:  # the loop is closed: the console is stopping
            pass

    def tagged(self, tag: str):
        """An object with the ``_push`` that :meth:`common.bus.Bus.subscribe` calls, tagging items."""
        q = self

        class _Tag:
            def _push(self, item, _tag=tag):
                q.push((_tag, item))

        return _Tag()

    def tagged_latest(self, tag: str):
        """:meth:`tagged` for :meth:`put_latest`: one slot per sample key (``item.key``)."""
        q = self

        class _Latest:
            def _push(self, item, _tag=tag):
                q.put_latest((_tag, item.key), (_tag, item))

        return _Latest()

    async def batch(self) -> list:
        """Everything queued, then the slots' newest items, waiting until there is something (on the loop)."""
        while True:
            with self._lock:
                if self._dq or self._latest:
                    items = list(self._dq) + list(self._latest.values())
                    self._dq.clear()
                    self._latest.clear()
                    return items
                self._ready.clear()
            await self._ready.wait()


class Bridge:
    """Subscribes to one site's fusion outputs and presence; answers the app's history queries."""

    def __init__(self, bus, site_name: str, sensors: list[tuple[str, str, str]], state, hub):
        self.bus, self.site, self.sensors = bus, site_name, sensors  # sensors: (rooftop, kind, id)
        self._camera_rooftop = {sid: roof for roof, kind, sid in sensors if kind == "camera"}
        self.state, self.hub = state, hub
        self.rejects = RejectCounter(log)
        self.queue: LoopQueue | None = None
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None
        self._decode_alert = fast_decoder(Alert)
        self._decode_tracks = fast_decoder(TrackList, max_bytes=16 << 20)
        self.agents_alive: set[str] = set()
        self.latency = LatencyHistogram(LATENCY_BUCKETS_MS)
        self.agent_status: dict[str, dict] = {}

    # -- start / stop (called on the loop) ------------------------------------------------
    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self.queue = q = LoopQueue(loop)
        self.bus.subscribe(keys.fusion(self.site, "alerts"), inbox=q.tagged("alert"))
        self.bus.subscribe(keys.fusion(self.site, "tracks"), inbox=q.tagged("tracks"))
        if self.state.crops is not None:
            self.bus.subscribe(keys.all_snapshots(self.site), inbox=q.tagged_latest("snapshot"))
        self.bus.watch_presence(keys.fusion(self.site, "service"), inbox=q.tagged("fusion_presence"))
        self.bus.watch_presence(keys.all_presence(self.site), inbox=q.tagged("agent_presence"))
        self._poller = threading.Thread(target=self._poll, name="console-poll", daemon=True)
        self._poller.start()

    def stop(self) -> None:
        """Stop polling; a query in flight is left to the bus's close (the poller is a daemon thread)."""
        self._stop.set()
        if self._poller is not None:
            self._poller.join(0.3)

    # -- the poller thread ------------------------------------------------------------------
    def _poll(self) -> None:
        last_agents = 0.0
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                routers = bool(self.bus.routers())
                status = None
                if routers:
                    replies = self.bus.query(keys.fusion(self.site, "status"), timeout_s=0.8)
                    status = json.loads(replies[0].payload) if replies else None
                self.queue.push(("status", (routers, status)))
                if routers and t0 - last_agents >= AGENT_STATUS_EVERY_S:
                    last_agents = t0
                    self.queue.push(("agent_status", self._agent_statuses()))
            except Exception as err:  # noqa: BLE001 -- a closing session or a bad reply: try again later
                log.debug("status poll failed: %s", err)
            self._stop.wait(max(0.05, STATUS_EVERY_S - (time.monotonic() - t0)))

    def _agent_statuses(self) -> dict[str, dict]:
        out = {}
        for roof, kind, sid in self.sensors:
            if sid not in self.agents_alive or self._stop.is_set():
                continue
            replies = self.bus.query(keys.status(self.site, roof, kind, sid), timeout_s=0.5)
            if replies:
                try:
                    out[sid] = json.loads(replies[0].payload)
                except ValueError:
                    self.rejects.reject("agent_status", "not JSON", sid)
        return out

    # -- the loop side ------------------------------------------------------------------------
    async def pump(self) -> None:
        """Forever: take what Zenoh queued, update the state, tell the pages."""
        while True:
            items = await self.queue.batch()
            self.handle(items, time.time_ns())

    def handle(self, items: list, now_ns: int) -> None:
        tracks_out: dict[int, dict] = {}
        for tag, item in items:
            if tag == "alert":
                try:
                    a = self._decode_alert(item.payload)
                except WireError as e:
                    self.rejects.reject(e.reason, str(e), item.key)
                    continue
                rec, trk = self.state.on_alert(a, now_ns)
                if trk is not None:
                    tracks_out.pop(trk["id"], None)
                queued_ns = time.time_ns()
                self.hub.broadcast({"type": "alert", "alert": rec, "track": trk, "queued_ns": queued_ns})
                ms = (queued_ns - a.published_ns) / 1e6
                self.latency.book(ms)
            elif tag == "tracks":
                try:
                    msg = self._decode_tracks(item.payload)
                except WireError as e:
                    self.rejects.reject(e.reason, str(e), item.key)
                    continue
                for rec in self.state.on_tracks(msg, now_ns):
                    tracks_out[rec["id"]] = rec
            elif tag == "snapshot":
                self._snapshot(item, now_ns)
            elif tag == "fusion_presence":
                self._set_health(fusion_alive=item.alive)
                log.info("fusion %s", kv(alive=item.alive))
            elif tag == "agent_presence":
                self._agent_presence(item)
            elif tag == "status":
                self._status(*item)
            elif tag == "agent_status":
                self.agent_status = item
        if tracks_out:
            self.hub.broadcast({"type": "tracks", "now_ns": now_ns, "tracks": list(tracks_out.values())})

    def _snapshot(self, item, now_ns: int) -> None:
        """A camera agent's crops into the state's crop store; garbage, a foreign key, another site or a
        camera not on its configured rooftop refused, counted."""
        try:
            snap = decode(item.payload, CameraSnapshot)
            sk = keys.parse_sensor_key(item.key)
        except WireError as e:
            self.rejects.reject(e.reason, str(e), item.key)
            return
        except ValueError as e:  # a key the subscription matched but the contract does not name
            self.rejects.reject("bad_key", str(e), item.key)
            return
        roof = self._camera_rooftop.get(snap.camera_id)
        if (sk.rooftop, sk.sensor_id) != (snap.rooftop, snap.camera_id):
            self.rejects.reject("key_mismatch", f"camera {snap.camera_id!r} put on another's key", item.key)
        elif snap.site != self.site:
            self.rejects.reject("site_mismatch", f"snapshot of site {snap.site!r}, not {self.site!r}", item.key)
        elif roof is not None and snap.rooftop != roof:
            self.rejects.reject("rooftop_mismatch", f"camera {snap.camera_id!r} is on rooftop {roof!r}, "
                                                 f"not {snap.rooftop!r}", item.key)
        elif roof is None or not self.state.crops.add(snap, now_ns):
            self.rejects.reject("unknown_camera", f"camera {snap.camera_id!r} is not in the site", item.key)

    def latency_histogram(self) -> dict:
        """Alert published -> queued for every page, ms: the metrics' histogram shape (cumulative)."""
        return self.latency.as_status()

    def _agent_presence(self, ev) -> None:
        try:
            sk = keys.parse_sensor_key(ev.key)
        except ValueError:
            return
        if sk.topic is None:
            (self.agents_alive.add if ev.alive else self.agents_alive.discard)(sk.sensor_id)

    def _status(self, router_connected: bool, status: dict | None) -> None:
        h = self.state.health
        sensors = {}
        for _roof, kind, sid in self.sensors:
            st = "unknown"
            if status is not None:
                st = ("online" if sid in status.get("sensors_online", []) else
                      "stale" if sid in status.get("sensors_stale", []) else
                      "offline" if sid in status.get("sensors_offline", []) else "unknown")
            agent = self.agent_status.get(sid, {})
            sensors[sid] = {"kind": kind, "state": st, "token": sid in self.agents_alive,
                            "skew_s": (status or {}).get("clock_skew_s", {}).get(sid),
                            "late": (status or {}).get("late", {}).get(sid, 0),
                            "rate_hz": _agent_rate_hz(agent),
                            "rejected": sum((agent.get("rejects") or agent.get("rejected") or {}).values())
                            if agent else None}
        new = {"router_connected": router_connected, "sensors": sensors,
               "fusion_status": status is not None,
               "fusion": None if status is None else {k: status.get(k) for k in ("tracks", "confirmed", "rates",
                                                                                   "rejected_total", "uptime_s")}}
        if not router_connected:
            new["fusion_alive"] = False
        changed = any(h.get(k) != v for k, v in new.items())
        h.update(new)
        if changed:
            self.hub.broadcast({"type": "health", "health": h})

    def _set_health(self, **kw) -> None:
        self.state.health.update(kw)
        self.hub.broadcast({"type": "health", "health": self.state.health})

    # -- history (blocking: call through asyncio.to_thread) -------------------------------------
    def _query_stored(self, topic: str, params: str, decode, what: str) -> list:
        """Fusion's ``topic`` queryable (ONE msgpack array of encoded messages) -> the decoded messages;
        a reply or an item that does not decode is counted, the rest kept."""
        replies = self.bus.query(f"{keys.fusion(self.site, topic)}?{params}", timeout_s=5.0)
        if not replies:
            raise TimeoutError(f"the fusion {what} did not answer (is fusion running?)")
        out = []
        for r in replies:
            try:
                items = msgpack.unpackb(r.payload, raw=False)
            except Exception:  # noqa: BLE001
                self.rejects.reject("malformed", f"{what} reply is not msgpack", r.key)
                continue
            for x in items if isinstance(items, list) else []:
                try:
                    out.append(decode(x))
                except WireError as e:
                    self.rejects.reject(e.reason, str(e), r.key)
        return out

    def history(self, since_ns: int, until_ns: int | None = None, limit: int = 20000) -> list[dict]:
        """Alerts with ``since_ns <= published_ns < until_ns`` from the fusion history queryable."""
        from services.console.state import alert_json

        params = f"since_ns={int(since_ns)};limit={int(limit)}" + (f";until_ns={int(until_ns)}" if until_ns else "")
        return [alert_json(a) for a in self._query_stored("history", params, self._decode_alert, "history")]

    def track_history(self, since_ns: int, until_ns: int, step_ns: int, limit: int = 5000) -> list[dict]:
        """Stored track lists in ``[since_ns, until_ns)``, the first of each ``step_ns``, from the fusion
        track-history queryable (a fusion keeping none does not answer): ``[{"t_ns", "tracks": [track
        record, ...]}, ...]`` in time order."""
        from services.console.state import track_json

        params = f"since_ns={int(since_ns)};until_ns={int(until_ns)};step_ns={max(1, int(step_ns))};limit={int(limit)}"
        lists = self._query_stored("track_history", params, self._decode_tracks, "track history")
        return [{"t_ns": int(m.stamp_ns), "tracks": [_replay_record(track_json(t)) for t in m.tracks
                                                     if t.state != "tentative"]} for m in lists]
