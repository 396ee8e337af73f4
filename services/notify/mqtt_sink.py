"""MQTT sink: alerts on per-site/severity/zone topics (QoS 1) and each track's state retained.

Topics (``<p>`` is ``topic_prefix``, default ``uavfuse``)::

    <p>/<site>/alerts/<severity>/<zone>   every alert the sink takes, QoS 1, not retained: one
                                          message per zone the alert is about (its ``zone``, else
                                          each of its ``zones``), ``none`` when it names none
    <p>/<site>/tracks/<track_id>          the track's last state, QoS 1, retained; a ``lost``
                                          alert clears it (an empty retained message)

Payloads are the same JSON document a webhook receives (:mod:`services.notify.routing`); the
track state is a summary of it (:func:`track_state`). Track states follow the track's own
events (``new``, ``update``, ``zone_*`` and ``lost``) of the severities the sink takes, even
when the sink's ``events`` leave ``update`` out of the alert topics; ``ack`` and
``escalate`` touch no track state.

The client is paho-mqtt 2.x on its own network thread (``loop_start``), connecting in the
background and reconnecting (1 s, doubling to 30 s) on its own, so the service starts and
runs while the broker is down. The worker publishes a notification's messages and waits for
their PUBACKs; a message published while the link is down is kept by the client and sent when
it is back. A notification not acknowledged within ``deliver_within_s`` of its arrival goes to
the dead letter (``failed``; the client may still deliver it later: at least once).
"""

from __future__ import annotations

import json
import logging
import os
import ssl
import threading
import time
from pathlib import Path

import paho.mqtt.client as mqtt

from common.logs import kv
from common.notify_config import MqttSink
from services.notify.dead_letter import DeadLetter
from services.notify.delivery import GiveUp, Notification, SinkWorker
from services.notify.signing import SecretError

__all__ = ["MqttWorker", "alert_topics", "track_state", "track_topic"]

log = logging.getLogger("uavfuse.notify.mqtt")
TRACK_EVENTS = frozenset({"new", "update", "zone_enter", "zone_dwell", "zone_exit", "zone_approach"})
STATE_FIELDS = ("track_id", "alert_id", "event", "severity", "label", "confidence", "zones", "p_enu_m", "v_enu_mps",
                "lat_deg", "lon_deg", "alt_m", "sensors", "stamp_ns", "published_ns")
MAX_RETAINED = 100_000  # tracks followed at once (a fusion restart leaves tracks never lost)


def alert_topics(prefix: str, site: str, n: Notification) -> list[str]:
    """The alert topics of one notification (one per zone it is about, ``none`` for none)."""
    zone = n.doc.get("zone")
    zones = [zone] if zone else list(n.zones) or ["none"]
    return [f"{prefix}/{site}/alerts/{n.severity}/{z}" for z in zones]


def track_topic(prefix: str, site: str, track_id: int) -> str:
    return f"{prefix}/{site}/tracks/{track_id}"


def track_state(n: Notification) -> bytes:
    """The retained track state: a summary of the alert document (JSON)."""
    return json.dumps({k: n.doc.get(k) for k in STATE_FIELDS}, separators=(",", ":")).encode()


def _password(cfg: MqttSink) -> str | None:
    if cfg.password_file:
        try:
            return (Path(cfg.password_file).read_text(encoding="utf-8").splitlines() or [""])[0].strip()
        except OSError as err:
            raise SecretError(f"cannot read password_file {cfg.password_file}: {err.strerror or err}") from None
    if cfg.password_env:
        if not os.environ.get(cfg.password_env):
            raise SecretError(f"environment variable {cfg.password_env} (password_env) is not set")
        return os.environ[cfg.password_env]
    return None


class MqttWorker(SinkWorker):
    """The ``[notify.mqtt]`` broker: one paho client, one worker thread publishing in order."""

    kind = "mqtt"

    def __init__(self, cfg: MqttSink, site: str, dead_letter: DeadLetter, rng=None):
        super().__init__(cfg, dead_letter, rng)
        self.site = site
        self._cond = threading.Condition()
        self._acked: set[int] = set()
        self._abandoned: set[int] = set()
        self._retained: set[int] = set()  # tracks whose state this sink retains (main thread)
        self.connected = False
        self.connections = 0
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=cfg.client_id or f"uavfuse-notify-{site}",
                                  protocol=mqtt.MQTTv311, clean_session=True)
        if cfg.username:
            self.client.username_pw_set(cfg.username, _password(cfg))
        if cfg.ca_file:
            self.client.tls_set(ca_certs=cfg.ca_file, certfile=cfg.cert_file, keyfile=cfg.key_file,
                                tls_version=ssl.PROTOCOL_TLS_CLIENT)
        self.client.reconnect_delay_set(1, 30)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_publish = self._on_publish

    # paho's network thread: only bookkeeping here
    def _on_connect(self, _c, _u, _flags, reason_code, _props) -> None:
        ok = not reason_code.is_failure
        with self._cond:
            self.connected = ok
            self.connections += ok
            self._cond.notify_all()
        log.info("broker %s", kv(sink=self.name, host=self.cfg.host, port=self.cfg.port, connected=ok,
                                 reason=str(reason_code)))

    def _on_disconnect(self, _c, _u, _flags, reason_code, _props) -> None:
        with self._cond:
            was, self.connected = self.connected, False
        if was:
            log.warning("broker lost %s", kv(sink=self.name, reason=str(reason_code)))

    def _on_publish(self, _c, _u, mid, _reason_code, _props) -> None:
        with self._cond:
            if mid in self._abandoned:
                self._abandoned.discard(mid)
                return
            self._acked.add(mid)
            self._cond.notify_all()

    def start(self) -> None:
        self.client.connect_async(self.cfg.host, self.cfg.port, keepalive=self.cfg.keepalive_s)
        self.client.loop_start()
        super().start()

    def stop_io(self) -> None:
        try:
            self.client.disconnect()
            self.client.loop_stop()
        except Exception as err:  # noqa: BLE001 -- closing a client whose link is gone must not raise at exit
            log.debug("closing the MQTT client: %s", err)

    def accepts(self, n: Notification) -> bool:
        """Main thread: whether ``n`` goes to the broker, deciding its alert topics and its track state.

        The alert topics follow the sink's severities and events. A track's retained state is
        kept from its first event of a severity the sink takes, follows every later event of the
        track (``update`` too, whatever its severity) and is cleared by its ``lost``.
        """
        n.to_topics = self.cfg.wants(n.severity, n.event)
        n.to_state = False
        if self.cfg.retain_tracks:
            tid, kept = n.track_id, n.track_id in self._retained
            if n.event in TRACK_EVENTS and (kept or n.severity in self.cfg.severities):
                n.to_state = True
                if not kept and len(self._retained) < MAX_RETAINED:
                    self._retained.add(tid)
            elif n.event == "lost" and kept:
                n.to_state = True
                self._retained.discard(tid)
        return n.to_topics or n.to_state

    def messages(self, n: Notification) -> list[tuple[str, bytes, bool]]:
        """(topic, payload, retain) for one notification (as :meth:`accepts` decided)."""
        p, site = self.cfg.topic_prefix, self.site
        out = [(t, n.body, False) for t in alert_topics(p, site, n)] if n.to_topics else []
        if n.to_state:
            out.append((track_topic(p, site, n.track_id), b"" if n.event == "lost" else track_state(n), True))
        return out

    def deliver(self, n: Notification) -> None:
        # counted from the alert's arrival here: one that waited in the queue through an outage goes sooner
        deadline = time.monotonic() + self.cfg.deliver_within_s - max(0.0, time.time() - n.received_ns / 1e9)
        msgs = self.messages(n)
        if not self._wait_connected(deadline):
            raise GiveUp("shutdown" if self.stopping else "failed", 1,
                         f"broker {self.cfg.host}:{self.cfg.port} not connected within {self.cfg.deliver_within_s:g} s")
        generation = self.connections
        mids = []
        for topic, payload, retain in msgs:
            info = self.client.publish(topic, payload, qos=1, retain=retain)
            if info.rc == mqtt.MQTT_ERR_QUEUE_SIZE:
                self._abandon(mids)
                raise GiveUp("failed", 1, "the MQTT client's queue is full")
            mids.append(info.mid)  # rc NO_CONN: queued by the client, sent when the link is back
        with self._cond:
            while not all(m in self._acked for m in mids):
                left = deadline - time.monotonic()
                if left <= 0 or self.stopping:
                    break
                self._cond.wait(min(left, 0.1))
            done = all(m in self._acked for m in mids)
            if done:
                self._acked.difference_update(mids)
        if self.connections != generation:
            self.retried()  # the link dropped and came back while these waited: the client resent them
        if not done:
            self._abandon(mids)
            raise GiveUp("shutdown" if self.stopping else "failed", 1,
                         f"no PUBACK within {self.cfg.deliver_within_s:g} s")

    def _wait_connected(self, deadline: float) -> bool:
        waited = False
        with self._cond:
            while not self.connected:
                left = deadline - time.monotonic()
                if left <= 0 or self.stopping:
                    return False
                waited = True
                self._cond.wait(min(left, 0.1))
        if waited:
            self.retried()
        return True

    def _abandon(self, mids: list[int]) -> None:
        with self._cond:
            for m in mids:
                if m in self._acked:
                    self._acked.discard(m)
                else:
                    self._abandoned.add(m)
