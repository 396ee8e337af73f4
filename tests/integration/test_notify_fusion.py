"""``uavfuse notify`` behind the real fusion service: what fusion stores is what the webhook gets.

Every alert fusion stores and a sink takes is delivered, signed, with the severity fusion
gave it.

A real router, the real fusion service fed with synthetic detections of one quadrotor (the
test process plays two cameras and a radar, as in ``test_fusion_service``), notify with one
webhook taking every severity and event, and fusion's own history as the record of what was
published.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode
from common.config import BusSettings, load_site
from common.messages import ALERT_EVENTS, Alert
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from services.fusion.history import AlertHistory
from tests.conftest import SITES, stop_process
from tests.integration.notify_support import (
    Receiver,
    read_dead_letter,
    sigterm,
    start_notify,
    webhook_toml,
    write_site,
)
from tests.integration.test_fusion_service import play, start_fusion, wait_alive

pytestmark = pytest.mark.slow


def test_every_alert_fusion_publishes_reaches_the_webhook(router, tmp_path):
    rx = Receiver("ok")
    site = write_site(tmp_path, webhook_toml("all", rx.url, severities=["info", "warning", "critical"],
                                             events=list(ALERT_EVENTS)))
    db = tmp_path / "history.sqlite"
    fusion = start_fusion(router, db)
    notify = start_notify(site, router)
    synth = DetectionSynth(load_site(SITES / "demo.toml"), np.random.default_rng(11), camera_score=0.9,
                           radar_score=0.8)
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            wait_alive(bus, keys.fusion("demo", "service"))
            wait_alive(bus, keys.notify("demo", "service"))
            target = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([2.0, 0.5, 0.0]),
                                     time.time_ns())
            play(bus, synth, target, 4.0)
        deadline = time.monotonic() + 15  # the target is gone: its track is lost (lose_after_s)
        while not any(d["event"] == "lost" for d in list(rx.delivered)) and time.monotonic() < deadline:
            time.sleep(0.1)
        stop_process(fusion)  # nothing more is published: what fusion stored is the whole record
        time.sleep(0.5)
        rc, took, out = sigterm(notify)
    finally:
        if notify.poll() is None:
            notify.kill()
        stop_process(fusion)
        rx.close()
    assert rc == 0 and took < 2.0, out
    history = AlertHistory(str(db))
    try:
        published = history.query()
    finally:
        history.close()
    stored = [decode(b, Alert) for b in published]
    print(f"\n{len(stored)} alerts stored by fusion: {sorted((a.event, a.severity) for a in stored)}")
    assert {"new", "lost"} <= {a.event for a in stored}, [a.event for a in stored]
    got = {d["alert_id"]: d for d in rx.delivered}
    dead = {d["alert"]["alert_id"] for d in read_dead_letter(tmp_path)}
    assert set(got) | dead == {a.alert_id for a in stored}  # every stored alert delivered or dead-lettered
    assert not dead, dead
    assert rx.bad_signatures == 0
    for a in stored:
        assert got[a.alert_id]["severity"] == (a.severity or "warning")
        assert got[a.alert_id]["event"] == a.event and got[a.alert_id]["track_id"] == a.track_id
