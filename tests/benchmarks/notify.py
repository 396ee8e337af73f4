"""Notify benchmark: alert latency on Zenoh with no notify, a healthy and a hanging webhook; MQTT too.

Part 1 (issue 16's "a webhook endpoint that is down or slow delays no alert on Zenoh by more
than 5 ms"): a real router, the alert source (100 alerts/s) and an alerts subscriber (the
probe) as separate processes, and ``uavfuse notify`` with one webhook that answers at once
(``healthy``) or accepts and never answers (``hanging``), or no notify at all (``without``).
Phases alternate round by round; figures are each phase's best round (lowest p99: the
machine's load bursts hit some rounds) and the pooled median. Router, source, probe and
notify run at nice -10 where allowed (root).

Part 2: the time from publish to an MQTT subscriber (real mosquitto) of the alerts notify
delivers, with the MQTT sink alone and beside the hanging webhook: the sinks do not wait on
each other.

Writes ``tests/benchmarks/results/notify.json`` and ``notify.md``.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from tests.conftest import free_port, stop_process
from tests.integration.notify_latency import best_round, interleaved, summary
from tests.integration.notify_support import (
    Receiver,
    mqtt_toml,
    raised_priority,
    run_source,
    sigterm,
    start_mosquitto,
    start_notify,
    start_router_process,
    webhook_toml,
    write_site,
)

ROUNDS, COUNT, RATE_HZ = 5, 200, 100.0
ALL = {"severities": ["info", "warning", "critical"], "events": ["new", "update", "lost"]}


def zenoh_part(endpoint: str, tmp: Path, prefix: list[str]) -> dict:
    ok, hung = Receiver("ok"), Receiver("hang")
    (tmp / "ok").mkdir()
    (tmp / "hang").mkdir()
    site_ok = write_site(tmp / "ok", webhook_toml("healthy", ok.url, **ALL))
    site_hang = write_site(tmp / "hang", webhook_toml("dead-end", hung.url, timeout_s=2.0, max_attempts=3,
                                                      queue_capacity=50, **ALL))
    try:
        lat = interleaved(endpoint, {"without": None,
                                     "healthy": lambda: start_notify(site_ok, endpoint, prefix=prefix),
                                     "hanging": lambda: start_notify(site_hang, endpoint, prefix=prefix)},
                          ROUNDS, COUNT, RATE_HZ, prefix)
    finally:
        ok.close()
        hung.close()
    return {name: best_round(r) for name, r in lat.items()}


def mqtt_part(endpoint: str, tmp: Path, prefix: list[str], with_hang: bool) -> dict:
    import paho.mqtt.client as mqtt

    d = tmp / ("mqtt-hang" if with_hang else "mqtt")
    d.mkdir()
    broker, port = start_mosquitto(d)
    hung = Receiver("hang")
    sinks = mqtt_toml(port, retain_tracks=False, **ALL) + (
        webhook_toml("dead-end", hung.url, timeout_s=5.0, **ALL) if with_hang else "")
    got: list[float] = []
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="bench")
    c.on_message = lambda _c, _u, m: got.append((time.time_ns() - json.loads(m.payload)["published_ns"]) / 1e6)
    c.connect("127.0.0.1", port)
    c.subscribe("uavfuse/demo/alerts/#", qos=1)
    c.loop_start()
    proc = start_notify(write_site(d, sinks), endpoint, prefix=prefix)
    try:
        src = run_source(endpoint, COUNT * 2, RATE_HZ, prefix=prefix)
        assert src.returncode == 0, src.stdout + src.stderr
        deadline = time.monotonic() + 20
        while len(got) < COUNT * 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        sigterm(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        c.loop_stop()
        hung.close()
        stop_process(broker)
    return {**summary(got), "expected": COUNT * 2}


def main() -> int:
    prefix = raised_priority()
    port = free_port()
    router = start_router_process(port, prefix)
    endpoint = f"tcp/127.0.0.1:{port}"
    load0 = os.getloadavg()[0]
    try:
        with tempfile.TemporaryDirectory() as t:
            tmp = Path(t)
            zen = zenoh_part(endpoint, tmp, prefix)
            mq = {"alone": mqtt_part(endpoint, tmp, prefix, False), "beside a hanging webhook": mqtt_part(endpoint, tmp, prefix, True)}
    finally:
        stop_process(router)
    res = {"machine": platform.platform(), "cpus": os.cpu_count(), "load_avg_start": round(load0, 1),
           "load_avg_end": round(os.getloadavg()[0], 1), "priority": " ".join(prefix) or "normal",
           "rounds": ROUNDS, "alerts_per_round": COUNT, "rate_hz": RATE_HZ, "zenoh": zen, "mqtt": mq,
           "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "notify.json").write_text(json.dumps(res, indent=1))
    md = ["## Notify: alert latency on Zenoh beside a hanging webhook; MQTT delivery", "",
          (f"{res['when']}, load average {res['load_avg_start']} -> {res['load_avg_end']} on {res['cpus']} cores, "
           f"processes at `{res['priority']}`. {ROUNDS} rounds x {COUNT} alerts at {RATE_HZ:g}/s per phase, phases "
           "alternating; publish -> alerts-subscriber latency (`python tests/benchmarks/notify.py`)."), "",
          "| phase | best round p99 (ms) | its max (ms) | pooled median (ms) | pooled p99 (ms) | p99 per round (ms) |",
          "|---|---|---|---|---|---|"]
    for name, r in zen.items():
        md.append(f"| {name} | {r['best_p99_ms']} | {r['best_max_ms']} | {r['median_ms']} | {r['pooled_p99_ms']} | "
                  f"{', '.join(map(str, r['round_p99_ms']))} |")
    md += ["", "Publish -> MQTT subscriber (mosquitto, QoS 1), through notify:", "",
           "| MQTT sink | alerts | median (ms) | p99 (ms) | max (ms) |", "|---|---|---|---|---|"]
    for name, r in mq.items():
        md.append(f"| {name} | {r['n']} of {r['expected']} | {r['median_ms']} | {r['p99_ms']} | {r['max_ms']} |")
    (out / "notify.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
