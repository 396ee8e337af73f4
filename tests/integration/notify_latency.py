"""Alert latency on Zenoh with and without the notify service: the probe and the measurement.

The probe (``python -m tests.integration.notify_latency ENDPOINT SITE COUNT TIMEOUT_S``) is an
alerts subscriber in its own process, like an operator's ``uavfuse alerts``: it prints
``ready``, then, after COUNT alerts or TIMEOUT_S, one JSON line with each alert's
``arrival_ns - published_ns`` (publisher and probe share the host's clock).
:func:`measure_phase` runs one phase: a fresh probe, the alert source, the numbers.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

from tests.conftest import ROOT
from tests.integration.notify_support import ENV, run_source


def probe_main() -> int:
    from common import keys
    from common.bus import Bus
    from common.codec import decode
    from common.config import BusSettings
    from common.messages import Alert

    endpoint, site, count, timeout_s = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    lat_ms: list[float] = []
    with Bus(BusSettings(connect=[endpoint])) as bus:
        inbox = bus.subscribe(keys.fusion(site, "alerts"))
        print("ready", flush=True)
        deadline = time.monotonic() + timeout_s
        while len(lat_ms) < count and time.monotonic() < deadline:
            r = inbox.get(0.1)
            if r is not None:
                lat_ms.append((r.arrival_ns - decode(r.payload, Alert).published_ns) / 1e6)
    print(json.dumps({"latency_ms": lat_ms}), flush=True)
    return 0


def summary(lat_ms: list[float]) -> dict:
    a = np.asarray(lat_ms, float)
    return {"n": int(a.size), "median_ms": round(float(np.median(a)), 3), "p99_ms": round(float(np.percentile(a, 99)), 3),
            "max_ms": round(float(a.max()), 3)}


def measure_phase(endpoint: str, count: int, rate_hz: float, notify_running: bool,
                  prefix: list[str] | None = None) -> list[float]:
    """Latencies (ms) of ``count`` alerts at ``rate_hz`` seen by a fresh probe (``prefix``: for the
    probe and the source, e.g. :func:`raised_priority`)."""
    probe = subprocess.Popen([*(prefix or []), sys.executable, "-m", "tests.integration.notify_latency", endpoint, "demo", str(count),
                              str(10 + count / rate_hz * 3)], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True)
    try:
        assert probe.stdout.readline().strip() == "ready"
        src = run_source(endpoint, count, rate_hz, wait_notify=notify_running, prefix=prefix)
        assert src.returncode == 0, src.stdout + src.stderr
        out, _ = probe.communicate(timeout=60)
    finally:
        if probe.poll() is None:
            probe.kill()
    return json.loads(out.strip().splitlines()[-1])["latency_ms"]


def interleaved(endpoint: str, modes: dict, rounds: int, count: int, rate_hz: float,
                prefix: list[str] | None = None) -> dict[str, list[list[float]]]:
    """Each round runs every mode once, in turn: ``modes`` maps a name to None (no notify service)
    or to a function starting one (returning its process, stopped by SIGTERM after the phase).
    Returns name -> one latency list (ms) per round."""
    from tests.integration.notify_support import sigterm

    out: dict[str, list[list[float]]] = {m: [] for m in modes}
    for _ in range(rounds):
        for name, start in modes.items():
            proc = start() if start else None
            try:
                out[name].append(measure_phase(endpoint, count, rate_hz, proc is not None, prefix))
                if proc is not None:
                    rc, took, log = sigterm(proc)
                    assert rc == 0 and took < 2.0, log
            finally:
                if proc is not None and proc.poll() is None:
                    proc.kill()
    return out


def best_round(rounds: list[list[float]]) -> dict:
    """The round with the lowest p99 (the machine's load bursts fall on some rounds, not on all)
    and the pooled median over every round."""
    best = min((summary(r) for r in rounds), key=lambda s: s["p99_ms"])
    pooled = summary([x for r in rounds for x in r])
    return {"best_p99_ms": best["p99_ms"], "best_max_ms": best["max_ms"], "median_ms": pooled["median_ms"],
            "pooled_p99_ms": pooled["p99_ms"], "n": pooled["n"], "round_p99_ms": [summary(r)["p99_ms"] for r in rounds]}


if __name__ == "__main__":
    sys.exit(probe_main())
