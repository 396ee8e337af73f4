"""Webhook delivery against real HTTP servers on loopback: signed, retried, dead-lettered, never lost."""

from __future__ import annotations

import json
import random
import time
from contextlib import contextmanager

import pytest

from common.messages import Alert
from common.notify_config import WebhookSink
from services.notify.dead_letter import DeadLetter
from services.notify.delivery import backoff_delay_s
from services.notify.routing import notification
from services.notify.webhook import WebhookWorker
from tests.integration.notify_support import SECRET, Receiver, self_signed_certificate


def _alert(i: int, event: str = "new") -> Alert:
    return Alert(site="demo", alert_id=i, track_id=i, event=event, stamp_ns=1, published_ns=2, label="quadrotor",
                 confidence=0.9, class_scores={"quadrotor": 0.9}, rule="max", sensors=["cam"])


@contextmanager
def _running(tmp_path, rx: Receiver | None, url: str | None = None, **opts):
    """A started webhook worker posting to ``rx`` (or ``url``); closed with its dead letter and ``rx``."""
    cfg = WebhookSink(name="hook", url=url or rx.url, secret_env="K", severities=["info", "warning", "critical"],
                      **{"backoff_initial_s": 0.05, "backoff_max_s": 0.2, **opts})
    dl = DeadLetter(tmp_path / "dl.jsonl")
    w = WebhookWorker(cfg, SECRET.encode(), "demo", dl, rng=random.Random(1))
    w.start()
    try:
        yield w
    finally:
        w.close(1.0)
        dl.close()
        if rx is not None:
            rx.close()


def _offer(w: WebhookWorker, i: int) -> None:
    n = notification(_alert(i), "warning", time.time_ns())
    assert w.accepts(n)
    w.offer(n)


def _wait(cond, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def _dead(tmp_path) -> list[dict]:
    p = tmp_path / "dl.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines()] if p.exists() else []


def test_delivers_signed_json_with_a_stable_delivery_id(tmp_path):
    rx = Receiver("ok")
    with _running(tmp_path, rx) as w:
        for i in range(5):
            _offer(w, i)
        _wait(lambda: w.snapshot().get("delivered", 0) == 5)
    assert rx.delivered_ids() == [0, 1, 2, 3, 4]  # in order
    assert rx.bad_signatures == 0
    assert rx.delivered[0]["severity"] == "warning"  # no severity on the alert: the default
    assert {h["X-Uavfuse-Delivery"] for h in rx.headers} == {f"demo-{i}" for i in range(5)}
    assert _dead(tmp_path) == []


def test_retries_with_backoff_until_the_receiver_recovers(tmp_path):
    rx = Receiver("flaky", fail_first=2)
    t0 = time.monotonic()
    with _running(tmp_path, rx, max_attempts=4) as w:
        _offer(w, 7)
        _wait(lambda: w.snapshot().get("delivered", 0) == 1)
    took = time.monotonic() - t0
    assert rx.attempts["demo-7"] == 3 and w.snapshot()["retried"] == 2
    assert [h["X-Uavfuse-Attempt"] for h in rx.headers] == ["1", "2", "3"]
    assert took >= 0.5 * 0.05 + 0.5 * 0.1  # at least half of each nominal wait
    assert _dead(tmp_path) == []


def test_a_refusing_receiver_is_not_retried_and_the_alert_is_dead_lettered(tmp_path):
    rx = Receiver("refuse")
    with _running(tmp_path, rx, max_attempts=5) as w:
        _offer(w, 3)
        _wait(lambda: w.snapshot().get("dead_lettered", 0) == 1)
    assert rx.attempts["demo-3"] == 1
    (line,) = _dead(tmp_path)
    assert line["reason"] == "refused" and line["error"] == "HTTP 400" and line["alert"]["alert_id"] == 3


def test_a_hanging_receiver_times_out_and_every_alert_is_delivered_or_dead_lettered(tmp_path):
    with _running(tmp_path, Receiver("hang"), timeout_s=0.2, max_attempts=2, queue_capacity=3) as w:
        for i in range(10):  # the first is taken by the worker, three wait, the rest overflow
            _offer(w, i)
        time.sleep(0.1)
        t0 = time.monotonic()
        w.close(0.3)
        closed_in = time.monotonic() - t0
    c = w.snapshot()
    dead = _dead(tmp_path)
    assert closed_in < 0.6
    assert c["offered"] == 10 and c.get("delivered", 0) + c["dead_lettered"] == 10
    assert sorted(d["alert"]["alert_id"] for d in dead) == list(range(10))
    reasons = {d["reason"] for d in dead}
    assert "overflow" in reasons and "shutdown" in reasons
    assert c["overflow"] == sum(d["reason"] == "overflow" for d in dead) >= 5


def test_retries_run_out_into_the_dead_letter_with_the_last_error(tmp_path):
    rx = Receiver("hang")
    with _running(tmp_path, rx, timeout_s=0.1, max_attempts=2) as w:
        _offer(w, 1)
        _wait(lambda: w.snapshot().get("dead_lettered", 0) == 1)
    (line,) = _dead(tmp_path)
    assert line["reason"] == "failed" and line["attempts"] == 2 and "timed out" in line["error"]
    assert rx.attempts["demo-1"] == 2


def test_a_receiver_that_is_not_there_is_retried_then_dead_lettered(tmp_path):
    from tests.conftest import free_port

    with _running(tmp_path, None, f"http://127.0.0.1:{free_port()}/x", max_attempts=3) as w:
        _offer(w, 1)
        _wait(lambda: w.snapshot().get("dead_lettered", 0) == 1)
    (line,) = _dead(tmp_path)
    assert line["reason"] == "failed" and line["attempts"] == 3 and "Refused" in line["error"]
    assert w.snapshot()["retried"] == 2


def test_https_with_the_sites_ca_file_delivers_and_without_it_is_refused(tmp_path):
    crt, key = self_signed_certificate(tmp_path)
    rx = Receiver("ok", tls=(crt, key))
    with _running(tmp_path, rx, ca_file=str(crt)) as w:
        _offer(w, 1)
        _wait(lambda: w.snapshot().get("delivered", 0) == 1)
    assert rx.delivered_ids() == [1] and rx.bad_signatures == 0
    rx = Receiver("ok", tls=(crt, key))
    with _running(tmp_path, rx, max_attempts=2) as w:  # the system's CAs do not know this certificate
        _offer(w, 2)
        _wait(lambda: w.snapshot().get("dead_lettered", 0) == 1)
    assert rx.delivered_ids() == []
    (line,) = _dead(tmp_path)
    assert line["reason"] == "failed" and "CERTIFICATE_VERIFY_FAILED" in line["error"]


@pytest.mark.parametrize("attempt", [1, 2, 3, 8, 30])
def test_backoff_is_exponential_capped_and_jittered(attempt):
    rng = random.Random(attempt)
    nominal = min(10.0, 0.5 * 2 ** (attempt - 1))
    delays = [backoff_delay_s(attempt, 0.5, 10.0, rng) for _ in range(200)]
    assert all(nominal / 2 <= d < nominal for d in delays)
    assert max(delays) - min(delays) > nominal / 4  # jitter spreads them


def test_a_receiver_that_wants_a_client_certificate_gets_ours_and_refuses_a_client_without(tmp_path):
    crt, key = self_signed_certificate(tmp_path)
    client_crt, client_key = self_signed_certificate(tmp_path, "notify-client")
    rx = Receiver("ok", tls=(crt, key), client_ca=client_crt)
    with _running(tmp_path, rx, ca_file=str(crt), cert_file=str(client_crt), key_file=str(client_key)) as w:
        _offer(w, 1)
        _wait(lambda: w.snapshot().get("delivered", 0) == 1)
    assert rx.delivered_ids() == [1]
    rx = Receiver("ok", tls=(crt, key), client_ca=client_crt)
    with _running(tmp_path, rx, ca_file=str(crt), max_attempts=1) as w:  # no client certificate
        _offer(w, 2)
        _wait(lambda: w.snapshot().get("dead_lettered", 0) == 1)
    assert rx.delivered_ids() == []


def test_a_client_certificate_needs_its_key_and_https():
    base = {"name": "x", "url": "https://h/x", "secret_env": "S", "severities": ["critical"]}
    WebhookSink(**base, cert_file="c", key_file="k")
    with pytest.raises(ValueError, match="both cert_file and key_file"):
        WebhookSink(**base, cert_file="c")
    with pytest.raises(ValueError, match="https"):
        WebhookSink(**{**base, "url": "http://h/x"}, cert_file="c", key_file="k")
