"""The MQTT sink with no broker to talk to: what waited past its deadline goes to the dead letter."""

from __future__ import annotations

import json
import time

from common.messages import Alert
from common.notify_config import MqttSink
from services.notify.dead_letter import DeadLetter
from services.notify.mqtt_sink import MqttWorker
from services.notify.routing import notification
from tests.conftest import free_port


def test_a_broker_that_never_comes_dead_letters_each_alert_within_its_deadline_from_arrival(tmp_path):
    dl = DeadLetter(tmp_path / "dl.jsonl")
    w = MqttWorker(MqttSink(host="127.0.0.1", port=free_port(), deliver_within_s=1.0), "demo", dl)
    w.start()
    t0 = time.monotonic()
    try:
        for i in range(5):
            n = notification(Alert(site="demo", alert_id=i, track_id=1, event="new", stamp_ns=1, published_ns=2,
                                   label="quadrotor", confidence=0.9, class_scores={"quadrotor": 0.9}, rule="max",
                                   sensors=["cam"]), "warning", time.time_ns())
            assert w.accepts(n)
            w.offer(n)
        deadline = time.monotonic() + 10
        while w.snapshot().get("dead_lettered", 0) < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        took = time.monotonic() - t0
    finally:
        w.close(0.5)
        dl.close()
    lines = [json.loads(x) for x in (tmp_path / "dl.jsonl").read_text().splitlines()]
    assert sorted(d["alert"]["alert_id"] for d in lines) == list(range(5))
    assert {d["reason"] for d in lines} == {"failed"} and "not connected" in lines[0]["error"]
    assert took < 3.0  # all five within ~1 s of arriving, not one after another (5 s)
