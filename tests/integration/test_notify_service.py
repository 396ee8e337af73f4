"""``uavfuse notify`` as a process: what each sink gets, the books, recovery, the stop, exit codes.

Against a real router, a separate alert publisher and real HTTP receivers."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request

from common import keys
from common.bus import Bus
from common.config import BusSettings
from tests.conftest import ROOT, SITES, free_port, uavfuse_cmd
from tests.integration.notify_support import (
    ENV,
    Receiver,
    expected_ids,
    read_dead_letter,
    run_source,
    sigterm,
    source_cmd,
    start_notify,
    webhook_toml,
    write_site,
)

COUNT = 60


def _site_taking_everything(tmp_path, rx: Receiver):
    """A site file whose one webhook (to ``rx``) takes every severity and track event."""
    return write_site(tmp_path, webhook_toml("all", rx.url, severities=["info", "warning", "critical"],
                                             events=["new", "update", "lost"]))


def _wait(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def test_each_sink_gets_its_severities_and_every_alert_is_delivered_or_dead_lettered(router, tmp_path):
    ok, flaky, hung = Receiver("ok"), Receiver("flaky", fail_first=1), Receiver("hang")
    sinks = (webhook_toml("critical-only", ok.url, severities=["critical"])
             + webhook_toml("everything", flaky.url, severities=["info", "warning", "critical"],
                            events=["new", "update", "lost"], backoff_initial_s=0.05, backoff_max_s=0.1)
             + webhook_toml("dead-end", hung.url, severities=["info", "warning", "critical"], timeout_s=0.3,
                            max_attempts=2, backoff_initial_s=0.05, queue_capacity=5))
    site = write_site(tmp_path, sinks)
    metrics_port = free_port()
    proc = start_notify(site, router, "--metrics-port", str(metrics_port))
    try:
        src = run_source(router, COUNT, 100.0)
        assert src.returncode == 0, src.stdout + src.stderr
        want = {
            "critical-only": expected_ids(COUNT, lambda ev, sev: sev == "critical" and ev != "update"),
            "everything": set(range(COUNT)),
            "dead-end": expected_ids(COUNT, lambda ev, sev: ev != "update"),
        }
        assert _wait(lambda: set(ok.delivered_ids()) == want["critical-only"]
                     and set(flaky.delivered_ids()) == want["everything"], 20), \
            (sorted(ok.delivered_ids()), len(flaky.delivered_ids()))
        with Bus(BusSettings(connect=[router])) as bus:
            assert bus.alive(keys.notify("demo", "service"))

            def status_now() -> dict:
                return json.loads(bus.query(keys.notify("demo", "status"), timeout_s=5)[0].payload)

            assert _wait(lambda: status_now()["delivered"]["everything"] == COUNT, 5)  # refreshed every 0.5 s
            status = status_now()
        metrics = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=5).read().decode()
        rc, took, out = sigterm(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        for r in (ok, flaky, hung):
            r.close()
    assert rc == 0 and took < 2.0, out
    assert status["counters"]["received"] == COUNT and status["rejected_total"] == 0 and status["dropped"] == 0
    assert status["delivered"]["everything"] == COUNT and status["retried"]["everything"] == COUNT
    assert 'uavfuse_delivered_total{key="everything",service="notify"} 60.0' in metrics
    assert "uavfuse_dead_lettered_total" in metrics and "uavfuse_retried_total" in metrics
    assert ok.bad_signatures == flaky.bad_signatures == 0
    assert len(ok.delivered_ids()) == len(set(ok.delivered_ids()))  # no duplicates once delivered
    dead = read_dead_letter(tmp_path)
    for name, rx in (("critical-only", ok), ("everything", flaky), ("dead-end", hung)):
        dl_ids = {d["alert"]["alert_id"] for d in dead if d["sink"] == name}
        assert set(rx.delivered_ids()) | dl_ids == want[name], name  # nothing lost ...
        assert not set(rx.delivered_ids()) & dl_ids, name             # ... and nothing booked twice
    hung_reasons = {d["reason"] for d in dead if d["sink"] == "dead-end"}
    assert hung_reasons <= {"failed", "overflow", "shutdown"} and "overflow" in hung_reasons


def test_exit_codes_say_what_is_wrong(router, tmp_path):
    def run(site, endpoint, env_extra=None):
        return subprocess.run(uavfuse_cmd("notify", "--site", str(site), "--connect", endpoint), cwd=ROOT,
                              env={**ENV, **(env_extra or {})}, capture_output=True, text=True, timeout=60,
                              check=False)

    res = run(write_site(tmp_path, None), router)
    assert res.returncode == 2 and "nothing to notify" in res.stderr
    res = run(SITES / "demo.toml", router)  # the demo's example webhook, its key variable not set
    assert res.returncode == 2 and "UAVFUSE_WEBHOOK_OPS" in res.stderr
    site = write_site(tmp_path, webhook_toml("a", "http://127.0.0.1:9/x"))
    res = run(site, router)  # UAVFUSE_TEST_SECRET not set
    assert res.returncode == 2 and "UAVFUSE_TEST_SECRET" in res.stderr
    res = run(site, f"tcp/127.0.0.1:{free_port()}", {"UAVFUSE_TEST_SECRET": "x"})
    assert res.returncode == 3, res.stderr


def test_bad_alerts_are_counted_and_logged_once_per_interval(router, tmp_path):
    rx = Receiver("ok")
    site = write_site(tmp_path, webhook_toml("a", rx.url, severities=["info", "warning", "critical"]))
    proc = start_notify(site, router)
    try:
        code = ("import sys,time; from common.bus import Bus; from common.config import BusSettings; "
                "from common import keys\nwith Bus(BusSettings(connect=[sys.argv[1]])) as b:\n"
                "  while not b.alive(keys.notify('demo','service'), 0.5): pass\n  time.sleep(0.3)\n"
                "  [b.put(keys.fusion('demo','alerts'), b'not msgpack', fanout=True) for _ in range(200)]\n"
                "  time.sleep(0.3)")
        subprocess.run([sys.executable, "-c", code, router], cwd=ROOT, env=ENV, check=True, timeout=60)
        with Bus(BusSettings(connect=[router])) as bus:
            assert _wait(lambda: json.loads(bus.query(keys.notify("demo", "status"), 5)[0].payload)
                         ["rejected"].get("malformed") == 200, 10)
        rc, _took, out = sigterm(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        rx.close()
    assert rc == 0
    assert sum("rejected" in line and "reason=malformed" in line for line in out.splitlines()) == 1, out
    assert rx.delivered == []


def test_alerts_lost_on_zenoh_are_fetched_back_from_fusions_history(router, tmp_path):
    rx = Receiver("ok")
    site = _site_taking_everything(tmp_path, rx)
    proc = start_notify(site, router)
    try:
        # ids 5, 15, 25, 35 go to the source's history but never onto Zenoh
        src = run_source(router, 40, 50.0, skip_every=10, linger_s=4.0)
        assert src.returncode == 0, src.stdout + src.stderr
        assert _wait(lambda: len(rx.delivered_ids()) >= 40, 10), sorted(rx.delivered_ids())
        with Bus(BusSettings(connect=[router])) as bus:
            assert _wait(lambda: json.loads(bus.query(keys.notify("demo", "status"), 5)[0].payload)
                         ["gap_recovery"].get("recovered") == 4, 5)
            status = json.loads(bus.query(keys.notify("demo", "status"), 5)[0].payload)
        rc, _took, out = sigterm(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        rx.close()
    assert rc == 0, out
    assert sorted(rx.delivered_ids()) == list(range(40))
    assert status["counters"]["received"] == 36 and status["alert_id_gaps"] == 4
    assert status["gap_recovery"] == {"requested": 4, "recovered": 4}
    assert read_dead_letter(tmp_path) == []


def test_alerts_published_while_notify_was_down_are_caught_up_at_its_start(router, tmp_path):
    rx = Receiver("ok")
    site = _site_taking_everything(tmp_path, rx)
    first = start_notify(site, router)
    try:
        assert run_source(router, 20, 50.0).returncode == 0
        assert _wait(lambda: len(rx.delivered_ids()) >= 20, 10)
        rc, _took, out = sigterm(first)  # writes the state file: last alert 19
        assert rc == 0, out
        # ids 20..39 are published while no notify runs; the source then keeps answering history queries
        src = subprocess.Popen(source_cmd(router, 20, 50.0, wait_notify=False, linger_s=15.0, first_id=20), cwd=ROOT,
                               env=ENV, stdout=subprocess.PIPE, text=True)
        assert src.stdout.readline().strip() == "ready" and src.stdout.readline().startswith("done")
        second = start_notify(site, router)
        try:
            assert _wait(lambda: len(rx.delivered_ids()) >= 40, 15), sorted(rx.delivered_ids())
            time.sleep(0.5)
            rc, _took, out = sigterm(second)
        finally:
            if second.poll() is None:
                second.kill()
            src.kill()
            src.wait()
    finally:
        if first.poll() is None:
            first.kill()
        rx.close()
    assert rc == 0 and "caught up" in out and "alerts=20" in out, out
    assert sorted(rx.delivered_ids()) == list(range(40))  # each once
    # the recovered alerts count as seen: a third start would not send them again
    assert json.loads((tmp_path / "dead-letter.jsonl.state").read_text())["last_alert_id"] == 39


def test_notify_says_ready_to_systemd_and_pings_its_watchdog(router, tmp_path):
    import socket

    from tests.integration.test_systemd_notify import _messages  # its notify-socket reader

    path = str(tmp_path / "sd.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    rx = Receiver("hang")  # the loop pings whatever the sinks are doing
    site = write_site(tmp_path, webhook_toml("a", rx.url, severities=["info", "warning", "critical"]))
    proc = subprocess.Popen(uavfuse_cmd("notify", "--site", str(site), "--connect", router), cwd=ROOT,
                            env={**ENV, "UAVFUSE_TEST_SECRET": "x", "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        sock.settimeout(30.0)
        assert sock.recv(512).startswith(b"READY=1")
        pings = _messages(sock, 2.2)
        assert 3 <= pings.count(b"WATCHDOG=1") <= 6, pings  # every 0.5 s for a 1 s watchdog
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)
        rx.close()
        sock.close()
