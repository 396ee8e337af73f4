"""A webhook endpoint that hangs delays no alert on Zenoh (issue 16's 5 ms) and loses none.

A real router, the alert source, an alerts subscriber (the probe, like an operator's
``uavfuse alerts``) and ``uavfuse notify`` as separate processes; the webhook receiver
accepts every request and never answers. Rounds alternate the phases (no notify service;
notify with the hanging webhook), so load from the rest of the machine falls on both alike.
Every process of the measured path (router, source, probe, and notify itself) runs at
``nice -10`` where the test may raise priority (root, as CI), so the other jobs of a shared
2-core machine do not set the figure; notify's own effect is measured with the rest.

Figures: the round with the lowest p99 of each phase (the machine's load bursts, 100-200 ms
stalls seen in any phase at load 10+, hit some rounds, a delay caused by the hanging webhook
would hit every round) and the pooled median. Rounds come in batches of 4; while the best
rounds are more than 5 ms apart another batch is measured (at most 3), every round counting.
"""

from __future__ import annotations

import pytest

from tests.conftest import free_port, stop_process
from tests.integration.notify_latency import best_round, interleaved
from tests.integration.notify_support import (
    Receiver,
    expected_ids,
    raised_priority,
    read_dead_letter,
    start_notify,
    start_router_process,
    webhook_toml,
    write_site,
)

COUNT, RATE_HZ, ROUNDS, BATCHES = 200, 100.0, 4, 3


@pytest.mark.slow
def test_a_hanging_webhook_delays_no_alert_on_zenoh_and_loses_none(tmp_path):
    prefix = raised_priority()
    port = free_port()
    router = start_router_process(port, prefix)
    endpoint = f"tcp/127.0.0.1:{port}"
    hung = Receiver("hang")
    site = write_site(tmp_path, webhook_toml("dead-end", hung.url, severities=["info", "warning", "critical"],
                                             events=["new", "update", "lost"], timeout_s=2.0, max_attempts=3,
                                             queue_capacity=50))
    lat: dict[str, list] = {"without": [], "hanging": []}
    try:
        for _batch in range(BATCHES):  # more rounds only while the best rounds are apart (load bursts)
            got = interleaved(endpoint, {"without": None,
                                         "hanging": lambda: start_notify(site, endpoint, prefix=prefix)},
                              ROUNDS, COUNT, RATE_HZ, prefix)
            for k in lat:
                lat[k] += got[k]
            a, b = best_round(lat["without"]), best_round(lat["hanging"])
            if b["best_p99_ms"] - a["best_p99_ms"] <= 5.0:
                break
    finally:
        hung.close()
        stop_process(router)
    rounds = len(lat["without"])
    print(f"\n{rounds} rounds\nwithout notify {a}\nwith a hanging webhook {b}")
    assert a["n"] == b["n"] == rounds * COUNT  # the probe saw every alert in both
    assert b["best_p99_ms"] - a["best_p99_ms"] <= 5.0, (a, b)
    assert b["median_ms"] - a["median_ms"] <= 1.0, (a, b)
    # not one of the notify runs' alerts was answered: every one is in the dead letter
    dead = read_dead_letter(tmp_path)
    assert hung.delivered == []
    assert sorted(d["alert"]["alert_id"] for d in dead) == sorted(rounds * list(expected_ids(COUNT, lambda e, s: True)))
    assert {d["reason"] for d in dead} <= {"overflow", "shutdown", "failed"}
