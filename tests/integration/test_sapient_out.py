"""``uavfuse sapient out`` against a DMM written from the standard: separate processes, real TCP, a real
router and the real fusion service fed by a synthetic detections player.

Registration first, StatusReports every period with the sensors' health, DetectionReports of the
fused track whose positions lie within their stated (1-sigma) errors of the truth, a look_at Task
acknowledged and its cue on Zenoh, a DMM killed and restarted mid-run with reports resuming within
5 s, and a stop within 2 s of SIGTERM.
"""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.config import BusSettings, load_site
from services.evaluation.synthetic import SyntheticTarget
from tests.conftest import SITES, free_port, stop_process
from tests.integration.sapient_support import (
    Player,
    normalised_errors,
    read_jsonl,
    start,
    start_dmm,
    start_fusion,
    wait_alive,
)

pytestmark = pytest.mark.slow


def test_sapient_out_registers_reports_survives_a_dmm_restart_and_acks_look_at(router, tmp_path):
    site = load_site(SITES / "demo.toml")
    port = free_port()
    first, second = tmp_path / "dmm1.jsonl", tmp_path / "dmm2.jsonl"
    dmm = start_dmm(port, first, task_after_s=1.0)
    fusion = start_fusion(router, tmp_path / "history.sqlite")
    bridge = start("sapient", "out", "--site", str(SITES / "demo.toml"), "--connect", router,
                   "--dmm", f"127.0.0.1:{port}", "--status-period", "1")
    dmm2 = None
    target = SyntheticTarget(1, "quadrotor", np.array([95.0, 65.0, 60.0]), np.array([1.5, 0.5, 0.0]), time.time_ns())
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            cues = bus.subscribe(keys.interop("demo", "sapient-out", "cue"))
            wait_alive(bus, keys.fusion("demo", "service"))
            wait_alive(bus, keys.interop("demo", "sapient-out", "service"))
            player = Player(router, site, [target], duration_s=16.0)
            player.start()
            time.sleep(7.0)
            dmm.send_signal(signal.SIGKILL)  # the DMM dies mid-run ...
            dmm.wait(5)
            time.sleep(1.0)
            restarted_ns = time.time_ns()
            dmm2 = start_dmm(port, second)   # ... and comes back on the same port
            player.join(30)
            time.sleep(1.0)
            status = json.loads(bus.query(keys.interop("demo", "sapient-out", "status"), 5)[0].payload)
            cue = [json.loads(r.payload) for r in cues.drain()]
        t0 = time.monotonic()
        bridge.send_signal(signal.SIGTERM)
        rc = bridge.wait(10)
        took = time.monotonic() - t0
        out = bridge.stdout.read()
    finally:
        for p in (bridge, fusion, dmm, dmm2):
            if p is not None:
                stop_process(p)
    assert rc == 0 and took < 2.0, out
    one, two = read_jsonl(first), read_jsonl(second)
    assert one and one[0]["kind"] == "registration", one[:2]
    assert one[0]["icd"] == "BSI Flex 335 v2.0" and "UAV" in one[0]["classes"]
    statuses = [r for r in one if r["kind"] == "status_report"]
    assert len(statuses) >= 3, [r["kind"] for r in one]
    # before the player starts no sensor is online (ERROR); then two of the demo's four cameras and one of its
    # two radars are played: the others are not healthy (WARNING, each named)
    assert statuses[0]["system"] == "SYSTEM_ERROR" and statuses[-1]["system"] == "SYSTEM_WARNING", statuses
    assert any("north-cam1" in f for f in statuses[-1]["faults"])
    assert statuses[-1]["coverage"] == len(site.cameras) + len(site.radars)
    reports = [r for r in one + two if r["kind"] == "detection_report" and r["state"] == "confirmed"]
    assert len(reports) >= 30, len(reports)
    assert len({r["object_id"] for r in one if r["kind"] == "detection_report"}) == 1  # one target, one object id
    assert reports[0]["cls"][0][0] == "UAV" and reports[0]["cls"][0][2] == ["Multirotor"]
    z = np.array([normalised_errors(r, site.site.origin, target) for r in reports])
    within = (np.abs(z) <= 3.0).all(axis=1)
    print("normalised errors: p50", np.median(np.abs(z), axis=0), "max", np.abs(z).max(axis=0), "within", within.mean())
    assert within.mean() >= 0.9, (within.mean(), np.abs(z).max(axis=0))
    assert (np.median(np.abs(z), axis=0) > 0.2).all()  # and the stated errors are not inflated to pass
    acks = [r for r in one if r["kind"] == "task_ack"]
    assert acks and acks[0]["task_id"] == "01JAAAAAAAAAAAAAAAAAAAAAAA" and acks[0]["status"] == "TASK_STATUS_ACCEPTED"
    assert cue and cue[0]["task_id"] == "01JAAAAAAAAAAAAAAAAAAAAAAA" and abs(cue[0]["lat_deg"] - 51.5078) < 1e-9
    assert two and two[0]["kind"] == "registration"
    resumed = [r["arrival_ns"] for r in two if r["kind"] == "detection_report"]
    assert resumed and (resumed[0] - restarted_ns) / 1e9 < 5.0, (resumed[:1], restarted_ns)
    print(f"reports resumed {(resumed[0] - restarted_ns) / 1e9:.2f} s after the DMM restart; {len(reports)} reports, "
          f"{len(statuses)} status reports, SIGTERM -> exit {took:.2f} s")
    assert status["counters"]["registrations"] >= 2 and status["registered"]


def test_bad_bus_data_is_counted_and_the_bridges_carry_on(router, tmp_path):
    port = free_port()
    dmm = start_dmm(port, tmp_path / "dmm.jsonl")
    out = start("sapient", "out", "--site", str(SITES / "demo.toml"), "--connect", router, "--dmm", f"127.0.0.1:{port}",
                "--status-period", "1")
    cot = start("cot", "--site", str(SITES / "demo.toml"), "--connect", router, "--tak", f"udp://127.0.0.1:{free_port()}")
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            for b in ("sapient-out", "cot"):
                wait_alive(bus, keys.interop("demo", b, "service"))
            for i in range(40):
                bus.put(keys.fusion("demo", "tracks"), b"\xc1 not msgpack" if i % 2 else b"\x81\xa1k\x01", fanout=True)
                bus.put(keys.fusion("demo", "alerts"), b"garbage", fanout=True)
            time.sleep(1.5)
            st = {b: json.loads(bus.query(keys.interop("demo", b, "status"), 5)[0].payload) for b in ("sapient-out", "cot")}
        assert out.poll() is None and cot.poll() is None
        # 40 bad alerts and 40 bad TrackLists each: refused and counted by reason (sapient out reads only the
        # newest of the TrackLists waiting at once, the others counted superseded)
        assert sum(st["cot"]["rejected"].values()) == 80, st["cot"]["rejected"]
        so = st["sapient-out"]
        assert sum(so["rejected"].values()) + so["counters"].get("tracklists_superseded", 0) == 80, so
        assert st["sapient-out"]["registered"]
    finally:
        for p in (out, cot, dmm):
            stop_process(p)
