"""The notify service's MQTT sink against a real mosquitto broker.

A real router and separate processes: topics per severity and zone, QoS 1, retained track
state cleared on lost, a broker that is down at start, a hanging webhook beside it."""

from __future__ import annotations

import json
import subprocess
import threading
import time

import paho.mqtt.client as mqtt
import pytest

from tests.conftest import stop_process
from tests.integration.notify_support import (
    MOSQUITTO,
    expected_ids,
    mqtt_toml,
    read_dead_letter,
    run_source,
    sigterm,
    start_mosquitto,
    start_notify,
    write_site,
)

pytestmark = pytest.mark.skipif(not __import__("os").path.exists(MOSQUITTO),
                                reason="mosquitto not installed (make sysdeps installs it)")


class Listener:
    """An MQTT subscriber (paho) recording (topic, payload, qos, retain, arrival_ns)."""

    def __init__(self, port: int, topic: str = "uavfuse/demo/#", session: str | None = None):
        self.messages: list[tuple[str, bytes, int, bool, int]] = []
        self._subscribed = threading.Event()
        self.c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=session or f"test-{time.monotonic_ns()}",
                             clean_session=session is None)
        self.c.on_message = lambda _c, _u, m: self.messages.append(
            (m.topic, m.payload, m.qos, bool(m.retain), time.time_ns()))
        self.c.on_subscribe = lambda *_a: self._subscribed.set()
        self.c.on_connect = lambda c, *_a: c.subscribe(topic, qos=1)
        self.c.connect("127.0.0.1", port)
        self.c.loop_start()
        assert self._subscribed.wait(10)

    def close(self) -> None:
        self.c.disconnect()
        self.c.loop_stop()


def _cleanup(proc: subprocess.Popen, *others) -> None:
    """Kill notify if it still runs; close the listeners and receivers, stop the brokers given (None: skipped)."""
    if proc.poll() is None:
        proc.kill()
    for x in others:
        if isinstance(x, subprocess.Popen):
            stop_process(x)
        elif x is not None:
            x.close()


def _wait(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not cond():
        time.sleep(0.05)
    return cond()


COUNT = 42  # tracks 1..11: 1..10 end with lost, track 11 ends after new, update


def test_alerts_by_severity_and_zone_qos1_and_retained_track_state(router, tmp_path):
    broker, port = start_mosquitto(tmp_path)
    listener = None
    proc = start_notify(write_site(tmp_path, mqtt_toml(port)), router)
    try:
        listener = Listener(port)
        src = run_source(router, COUNT, 100.0)
        assert src.returncode == 0, src.stdout + src.stderr
        want = expected_ids(COUNT, lambda ev, sev: ev != "update")
        alerts = lambda: [m for m in listener.messages if "/alerts/" in m[0]]
        assert _wait(lambda: len(alerts()) >= len(want) and len([m for m in listener.messages if "/tracks/" in m[0]])
                     >= COUNT, 15), listener.messages[-3:]
        time.sleep(0.3)
        late = Listener(port)  # a subscriber that comes later sees only the retained states
        assert _wait(lambda: late.messages, 5)
        time.sleep(0.5)
        late.close()
        rc, took, out = sigterm(proc)
    finally:
        _cleanup(proc, listener, broker)
    assert rc == 0 and took < 2.0, out
    got = {json.loads(p)["alert_id"]: (t, q) for t, p, q, _r, _a in alerts()}
    assert set(got) == want and len(alerts()) == len(want)  # each once, updates not on alert topics
    for topic, qos in got.values():
        doc_sev = topic.split("/")[3]
        assert topic == f"uavfuse/demo/alerts/{doc_sev}/none" and qos == 1
    tracks = [m for m in listener.messages if "/tracks/" in m[0]]
    assert all(q == 1 for _t, _p, q, _r, _a in tracks)
    cleared = {t for t, p, *_ in tracks if p == b""}
    assert cleared == {f"uavfuse/demo/tracks/{k}" for k in range(1, 11)}
    (retained,) = late.messages  # tracks 1..10 were cleared by their lost
    topic, payload, _q, is_retained, _a = retained
    assert topic == "uavfuse/demo/tracks/11" and is_retained
    assert json.loads(payload)["alert_id"] == COUNT - 1 and json.loads(payload)["event"] == "update"
    assert read_dead_letter(tmp_path) == []


def test_a_broker_down_at_start_gets_everything_once_it_is_up(router, tmp_path):
    # the listener's persistent session (QoS 1) is made first and kept by the broker across its
    # restart, so it gets every message whenever notify reconnects
    broker, port = start_mosquitto(tmp_path, persist=True)
    Listener(port, session="test-listener").close()
    stop_process(broker)
    broker = listener = None
    proc = start_notify(write_site(tmp_path, mqtt_toml(port, deliver_within_s=40.0, retain_tracks=False)), router)
    try:
        src = run_source(router, 20, 50.0)
        assert src.returncode == 0, src.stdout + src.stderr
        time.sleep(1.0)
        broker, _ = start_mosquitto(tmp_path, port, persist=True)
        listener = Listener(port, session="test-listener")
        want = expected_ids(20, lambda ev, sev: ev != "update")
        assert _wait(lambda: {json.loads(p)["alert_id"] for _t, p, *_ in listener.messages} == want, 30), \
            len(listener.messages)
        rc, took, out = sigterm(proc)
    finally:
        _cleanup(proc, listener, broker)
    assert rc == 0 and took < 2.0, out
    assert read_dead_letter(tmp_path) == []
    assert "broker" in out and "connected=True" in out


def test_a_hanging_webhook_does_not_hold_up_mqtt(router, tmp_path):
    from tests.integration.notify_support import Receiver, webhook_toml

    broker, port = start_mosquitto(tmp_path)
    hung = Receiver("hang")  # each attempt waits its 10 s timeout
    sinks = mqtt_toml(port, retain_tracks=False) + webhook_toml(
        "dead-end", hung.url, severities=["info", "warning", "critical"], timeout_s=10.0, max_attempts=3)
    proc = start_notify(write_site(tmp_path, sinks), router)
    listener = None
    try:
        listener = Listener(port)
        src = run_source(router, 40, 50.0)
        assert src.returncode == 0, src.stdout + src.stderr
        want = expected_ids(40, lambda ev, sev: ev != "update")
        assert _wait(lambda: len(listener.messages) >= len(want), 10), len(listener.messages)
        rc, took, out = sigterm(proc)
    finally:
        _cleanup(proc, listener, hung, broker)
    assert rc == 0 and took < 2.0, out
    delays_s = [(a - json.loads(p)["published_ns"]) / 1e9 for _t, p, _q, _r, a in listener.messages]
    assert {json.loads(p)["alert_id"] for _t, p, *_ in listener.messages} == want
    assert max(delays_s) < 3.0, max(delays_s)  # the webhook's first request was still hanging (10 s)
    dead = read_dead_letter(tmp_path)
    assert {d["sink"] for d in dead} == {"dead-end"}  # the webhook's notifications, stopped: none of MQTT's
    assert len(hung.attempts) == 1  # one request, hanging
