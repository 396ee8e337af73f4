"""The fusion-ingest ladders of the end-to-end benchmark (``tests/benchmarks/end_to_end.py``).

:func:`run_ingest` starts a real ``uavfuse router`` and the flood publisher
(:mod:`tests.benchmarks.e2e.probe`), then, per repeat, a ladder of offered rates into the real
``uavfuse fusion`` process (:func:`fusion_ladder`, figures read from its status queryable)
and the same ladder into the raw counting subscriber (:func:`raw_ladder`); the two
subscribers never run at once, and share the router, the publisher and the payloads.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from tests.benchmarks.e2e.probe import per_message_costs

__all__ = ["fusion_ladder", "raw_ladder", "run_ingest"]

ROOT = Path(__file__).resolve().parents[3]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
MAX_PER_STEP = {"fusion": 60_000, "raw": 2_000_000}  # a saturated fusion step drains its backlog before the next
SATURATED = 0.8  # a step is saturated when the subscriber takes less than this share of the send rate


def _uavfuse(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def _cpu_s(pid: int) -> float | None:
    try:
        parts = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Child:
    """A child speaking one JSON line per request on stdin/stdout (read on a thread)."""

    def __init__(self, argv: list[str], log_path: Path):
        self.proc = subprocess.Popen(argv, cwd=ROOT, env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=log_path.open("w"), text=True, bufsize=1)
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def reply(self, timeout_s: float) -> str:
        return self.lines.get(timeout=timeout_s)

    def stop(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        _stop(self.proc)


def _status(bus, site_name: str, tries: int = 1) -> dict | None:
    """The fusion service's status (JSON), or None when it did not answer in ``tries`` x 2 s."""
    from common import keys

    for _ in range(tries):
        replies = bus.query(keys.fusion(site_name, "status"), timeout_s=2.0)
        if replies:
            return json.loads(replies[0].payload)
    return None


def fusion_ladder(flood: Child, endpoint: str, site_path: Path, site_name: str, rates, step_s: float,
                  tmp: Path, tag: str) -> list[dict]:
    """The real fusion service under the flood, one step per rate; its own counters per step."""
    from common import keys
    from common.bus import Bus
    from common.config import BusSettings

    proc = subprocess.Popen(_uavfuse("fusion", "--site", str(site_path), "--connect", endpoint, "--history-db",
                                     str(tmp / f"history-{tag}.sqlite"), "--log-level", "warning"),
                            cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=(tmp / f"fusion-{tag}.log").open("w"))
    rows, saturated = [], 0
    try:
        with Bus(BusSettings(connect=[endpoint])) as bus:  # opened after the child is spawned
            deadline = time.monotonic() + 60
            while not bus.alive(keys.fusion(site_name, "service"), 0.5):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("fusion did not come up: " + (tmp / f"fusion-{tag}.log").read_text()[-2000:])
            time.sleep(1.0)  # the subscriber's declaration reaches the flood's publishers
            for rate in rates:
                st0 = _status(bus, site_name, tries=5)
                if st0 is None:
                    raise RuntimeError("the fusion service's status queryable does not answer")
                cpu0 = _cpu_s(proc.pid)
                t0 = time.monotonic()
                flood.send(f"step {rate} {step_s} {MAX_PER_STEP['fusion']}")
                st1, samples, sent, series = st0, [], None, [(0.0, st0["counters"].get("messages", 0))]
                last_rates, stable_since = st0["rates"], None
                while time.monotonic() - t0 < step_s + 60:
                    time.sleep(0.2)
                    st = _status(bus, site_name)
                    t = time.monotonic() - t0
                    if st is None:
                        continue
                    st1 = st
                    m = st["counters"].get("messages", 0)
                    if m != series[-1][1]:
                        series.append((t, m))
                        stable_since = None
                    elif stable_since is None:
                        stable_since = t
                    if st["rates"] != last_rates:
                        samples.append((t, st["rates"]["messages_per_s"]))
                        last_rates = st["rates"]
                    if sent is None:
                        try:
                            sent = json.loads(flood.lines.get_nowait())
                        except queue.Empty:
                            pass
                    # done when every message sent was handled or dropped from the inbox (the
                    # service refreshes its counters once per loop, which can take seconds when
                    # it is overloaded, so a still counter alone does not mean idle)
                    m0 = st0["counters"].get("messages", 0)
                    dropped = st.get("inbox_dropped", 0) - st0.get("inbox_dropped", 0)
                    if sent is not None and (m - m0 + dropped >= sent["sent"] or
                                             (stable_since and t - stable_since > 10.0)):
                        break
                if sent is None:
                    sent = json.loads(flood.reply(30))
                cpu_s = (_cpu_s(proc.pid) or 0.0) - (cpu0 or 0.0)
                rows.append(_fusion_row(rate, sent, st0, st1, series, samples, cpu_s))
                print(json.dumps({"fusion": rows[-1]}), flush=True)
                row = rows[-1]
                saturated = saturated + 1 if (row["accepted_per_s"] or 0) < SATURATED * (row["send_rate_per_s"] or 0) \
                    else 0
                if saturated >= 2:
                    break
            final = _status(bus, site_name, tries=5) or {}
    finally:
        _stop(proc)
    if rows:
        rows[-1]["final_status"] = {k: final.get(k) for k in ("counters", "rejected", "inbox_dropped", "late", "fused_messages",
                                                              "over_rate", "seq_gaps", "pending_in_windows")}
    return rows


def _fusion_row(rate, sent, st0, st1, series, samples, cpu_s) -> dict:
    """One step's figures from the status snapshots seen (``series``: (s after the step began, messages)).

    When the service handled every message within 0.8 s of the last one sent, it kept the
    publisher's pace and its rate is that pace. Otherwise (a backlog) the busy rate is counted
    between the first and the last snapshot that changed (each lags the service's work by up
    to one loop, 0.5 s, at either end); the
    accepted rate is that times the share of handled messages the engine accepted (a
    message the service handles after its window was released is refused ``late``: cheap,
    and not fused).
    """
    c0, c1 = st0["counters"], st1["counters"]
    handled = c1.get("messages", 0) - c0.get("messages", 0)
    accepted = c1.get("accepted", 0) - c0.get("accepted", 0)
    n_sent = sent["sent"] if sent else 0
    changed = series[1:]
    t_done = changed[-1][0] if changed else None
    rate_span = None
    if len(changed) >= 2 and changed[-1][0] > changed[0][0]:
        rate_span = (changed[-1][1] - changed[0][1]) / (changed[-1][0] - changed[0][0])
    elif t_done:
        rate_span = handled / t_done
    inner = [r for t, r in samples if t >= 1.5 and (t_done is None or t < t_done)]  # the service's own >= 1 s rates
    share = accepted / handled if handled else 0.0
    # kept up: everything handled within a snapshot period (0.5 s) + a poll of the last send, so
    # the service went at the publisher's pace (the span would count the idle tail as busy)
    kept_up = bool(sent and handled >= n_sent and t_done is not None and t_done <= sent["wall_s"] + 0.8)
    if kept_up:
        rate_span = handled / sent["wall_s"]
    return {"offered_per_s": rate, "sent": n_sent, "send_rate_per_s": sent["send_rate_per_s"] if sent else None,
            "handled": handled, "accepted": accepted, "handled_share": round(handled / n_sent, 3) if n_sent else 0.0,
            "accepted_share": round(share, 3),
            "processed_per_s": round(rate_span, 1) if rate_span else 0.0,
            "accepted_per_s": round(rate_span * share, 1) if rate_span else 0.0,
            "status_rate_median_per_s": statistics.median(inner) if inner else None, "rate_samples": len(inner),
            "kept_up": kept_up, "busy_s": round(t_done, 2) if t_done else None,
            "fusion_cpu_cores": round(cpu_s / t_done, 2) if t_done else None,
            "inbox_dropped": st1.get("inbox_dropped", 0) - st0.get("inbox_dropped", 0),
            "fused": (fused := st1.get("fused_messages", 0) - st0.get("fused_messages", 0)),
            "fused_per_s": round(fused / sent["wall_s"], 1) if sent and sent.get("wall_s") else None,
            "over_rate": st1.get("over_rate_total", 0) - st0.get("over_rate_total", 0),
            "seq_gaps": sum(st1.get("seq_gaps", {}).values()) - sum(st0.get("seq_gaps", {}).values()),
            "rejected": {k: v - st0["rejected"].get(k, 0) for k, v in st1["rejected"].items()
                         if v - st0["rejected"].get(k, 0)}}


def raw_ladder(flood: Child, endpoint: str, site_name: str, rates, step_s: float, tmp: Path, tag: str,
               role: str = "count") -> list[dict]:
    """A counting subscriber under the same flood: raw zenoh-python (``count``) or the Bus stream (``drain``)."""
    from common import keys

    sub = Child([sys.executable, "-m", "tests.benchmarks.e2e.probe", role, endpoint,
                 keys.all_detections(site_name)], tmp / f"{role}-{tag}.log")
    rows, saturated = [], 0
    try:
        if sub.reply(30) != "ready":
            raise RuntimeError("raw subscriber did not start")
        time.sleep(1.0)
        for rate in rates:
            sub.send("snap")
            sub.reply(10)
            cpu0 = _cpu_s(sub.proc.pid)
            flood.send(f"step {rate} {step_s} {MAX_PER_STEP['raw']}")
            sent = json.loads(flood.reply(step_s + 60))
            time.sleep(0.5)
            sub.send("snap")
            got = json.loads(sub.reply(10))
            cpu_s = (_cpu_s(sub.proc.pid) or 0.0) - (cpu0 or 0.0)
            span_s = (got["last_ns"] - got["first_ns"]) / 1e9
            recv_rate = (got["n"] - 1) / span_s if got["n"] > 1 and span_s > 0 else 0.0
            rows.append({"offered_per_s": rate, "sent": sent["sent"], "send_rate_per_s": sent["send_rate_per_s"],
                         "received": got["n"], "handled_share": round(got["n"] / sent["sent"], 3) if sent["sent"] else 0,
                         "processed_per_s": round(recv_rate, 1), "bytes": got["bytes"],
                         "subscriber_cpu_cores": round(cpu_s / max(span_s, 1e-3), 2)})
            print(json.dumps({"raw": rows[-1]}), flush=True)
            saturated = saturated + 1 if rows[-1]["handled_share"] < SATURATED else 0
            if saturated >= 2:
                break
    finally:
        sub.stop()
    return rows


def run_ingest(site_path: Path, rates, step_s: float, repeats: int) -> dict:
    from common.config import load_site
    from services.sim.deployment import free_port
    from tests.conftest import wait_port

    site = load_site(site_path)
    name = site.site.name
    tmp = Path(tempfile.mkdtemp(prefix="uavfuse-e2e-ingest-"))
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen(_uavfuse("router", "--listen", endpoint, "--log-level", "warning"), cwd=ROOT, env=ENV,
                              stdout=subprocess.DEVNULL, stderr=(tmp / "router.log").open("w"))
    flood = None
    runs = []
    try:
        wait_port(port, timeout_s=15.0)
        flood = Child([sys.executable, "-m", "tests.benchmarks.e2e.probe", "flood", endpoint, str(site_path)],
                      tmp / "flood.log")
        ready = flood.reply(60)
        if not ready.startswith("ready "):
            raise RuntimeError(f"flood publisher did not start: {ready!r}")
        sizes = json.loads(ready[len("ready "):])
        for rep in range(repeats):
            fus = fusion_ladder(flood, endpoint, site_path, name, rates, step_s, tmp, f"r{rep}")
            raw = raw_ladder(flood, endpoint, name, rates, step_s, tmp, f"r{rep}")
            stream = raw_ladder(flood, endpoint, name, [0], step_s, tmp, f"r{rep}", role="drain")
            runs.append({"fusion": fus, "raw": raw, "bus_stream": stream, "load_1min": os.getloadavg()[0]})
    finally:
        if flood is not None:
            flood.stop()
        _stop(router)
    cap_f = [max(r["accepted_per_s"] for r in run["fusion"]) for run in runs if run["fusion"]]
    cap_h = [max(r["processed_per_s"] for r in run["fusion"]) for run in runs if run["fusion"]]
    cap_r = [max(r["processed_per_s"] for r in run["raw"]) for run in runs if run["raw"]]
    cap_s = [max(r["processed_per_s"] for r in run["bus_stream"]) for run in runs if run.get("bus_stream")]
    fus, raw = statistics.median(cap_f) if cap_f else None, statistics.median(cap_r) if cap_r else None
    unpaced = [r for run in runs for r in run["raw"] if r["offered_per_s"] == 0]
    pub_bound = bool(unpaced) and all(r["processed_per_s"] >= 0.95 * r["send_rate_per_s"] for r in unpaced)
    return {"site": str(site_path.relative_to(ROOT)) if site_path.is_relative_to(ROOT) else str(site_path),
            "message_sizes": sizes, "step_s": step_s, "max_messages_per_step": MAX_PER_STEP, "repeats": repeats,
            "runs": runs, "fusion_capacity_per_s": cap_f, "fusion_handled_max_per_s": cap_h, "raw_capacity_per_s": cap_r,
            "fusion_ingest_per_s_median": fus, "raw_per_s_median": raw, "bus_stream_capacity_per_s": cap_s,
            "bus_stream_per_s_median": statistics.median(cap_s) if cap_s else None,
            "ratio": round(fus / raw, 4) if fus and raw else None, "raw_publisher_bound": pub_bound,
            "per_message_cpu_us": per_message_costs(site_path),
            "logs": str(tmp)}
