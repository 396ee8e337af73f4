"""Optional Prometheus metrics endpoint for a service (``--metrics-port``; off by default).

The service's own status snapshot (the same dict its status queryable serves) is exported
on each scrape: every number becomes a metric ``uavfuse_<name>`` labelled with the service,
and every mapping of numbers (e.g. ``rejected`` by reason) one with a ``key`` label. Fields
that only ever grow (:data:`COUNTER_FIELDS`: messages, rejections, drops, ...) are typed
*counter* and exposed as ``uavfuse_<name>_total``, so ``rate()`` works on them; everything
else (rates, uptime, tracks, ages) is a gauge. A ``<name>_total`` status field whose
``<name>`` is also a counter mapping is left out (it is the mapping's sum, and would be the
same metric name). ``uavfuse_build_info{service, version} 1`` says which version runs. A status
field shaped ``{"histogram": true, "buckets": {le: cumulative count}, "sum", "count"}`` (fusion's
``alert_latency_ms``: capture -> alert published) is a Prometheus histogram.
Nothing is computed twice and nothing runs unless scraped.
"""

from __future__ import annotations

import bisect
import logging
import re
from typing import Callable

__all__ = ["COUNTER_FIELDS", "LatencyHistogram", "counter_metrics", "flatten_status", "histograms",
           "start_metrics_endpoint"]

log = logging.getLogger("uavfuse.metrics")
_NAME = re.compile(r"[^a-zA-Z0-9_]")
# status fields (top level) that only grow while the process runs: Prometheus counters
COUNTER_FIELDS = frozenset({
    "offered", "delivered", "retried", "dead_lettered", "dead_letter_reasons", "overflow", "alert_id_gaps",  # notify
    "gap_recovery",  # notify
    "counters", "rejected", "rejected_total", "rejects", "late", "over_rate", "over_rate_total", "seq_gaps",
    "duplicates", "engine_rejected", "inbox_dropped", "dropped", "dwells", "published", "detections",
    "fused_messages", "tls_refused", "acl_denied", "acl_withheld",
    "zenoh_warnings",
})


def _metric_name(*parts: str) -> str:
    return "uavfuse_" + "_".join(_NAME.sub("_", p) for p in parts if p)


def flatten_status(status: dict, prefix: str = "") -> dict[str, dict[str | None, float]]:
    """Status dict -> {metric name: {key label or None: value}} (non-numbers skipped)."""
    out: dict[str, dict[str | None, float]] = {}
    for k, v in status.items():
        name = _metric_name(prefix, str(k))
        if isinstance(v, bool):
            out.setdefault(name, {})[None] = float(v)
        elif isinstance(v, (int, float)):
            out.setdefault(name, {})[None] = float(v)
        elif isinstance(v, dict):
            flat = {str(kk): float(vv) for kk, vv in v.items() if isinstance(vv, (int, float))
                    and not isinstance(vv, bool)}
            if flat:
                out.setdefault(name, {}).update(flat)
        elif isinstance(v, list):
            out.setdefault(_metric_name(prefix, str(k), "count"), {})[None] = float(len(v))
    return out


def histograms(status: dict) -> dict[str, dict]:
    """Metric name -> the histogram fields of ``status`` (see the module notes)."""
    return {_metric_name(str(k)): v for k, v in status.items()
            if isinstance(v, dict) and v.get("histogram") is True and isinstance(v.get("buckets"), dict)}


def counter_metrics(flat: dict[str, dict]) -> set[str]:
    """The names in ``flatten_status(...)`` that are counters (see :data:`COUNTER_FIELDS`)."""
    return {n for n in flat if n in {_metric_name(f) for f in COUNTER_FIELDS}}


def start_metrics_endpoint(port: int, service: str, status_fn: Callable[[], dict], addr: str = "0.0.0.0"):
    """Serve ``status_fn()`` as Prometheus gauges on ``http://addr:port/metrics``.

    Returns the server (``.shutdown()`` to stop) or None when the port cannot be bound
    (logged; the service runs on without metrics).
    """
    from prometheus_client import CollectorRegistry, start_http_server
    from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily

    from common.version import package_version

    version = package_version()

    class _StatusCollector:
        def collect(self):
            try:
                status = status_fn()
                hists = histograms(status)
                flat = flatten_status({k: v for k, v in status.items() if _metric_name(str(k)) not in hists})
            except Exception as err:  # a scrape must never hurt the service
                log.warning("metrics snapshot failed: %s", err)
                return
            counters = counter_metrics(flat)
            info = GaugeMetricFamily("uavfuse_build_info", "uavfuse version running", labels=["service", "version"])
            info.add_metric([service, version], 1.0)
            yield info
            for name, h in sorted(hists.items()):
                fam = HistogramMetricFamily(name, f"uavfuse status histogram {name}", labels=["service"])
                fam.add_metric([service], [(le, float(n)) for le, n in h["buckets"].items()], float(h.get("sum", 0)))
                yield fam
            for name, values in sorted(flat.items()):
                if name.endswith("_total") and name[:-len("_total")] in counters:
                    continue  # the sum of a counter mapping: same metric name as the mapping
                labelled = any(k is not None for k in values)
                family = CounterMetricFamily if name in counters else GaugeMetricFamily
                g = family(name, f"uavfuse status field {name}", labels=["service", "key"] if labelled else ["service"])
                for key, val in values.items():
                    g.add_metric([service, key or ""] if labelled else [service], val)
                yield g

    registry = CollectorRegistry()
    registry.register(_StatusCollector())
    try:
        server, _thread = start_http_server(port, addr=addr, registry=registry)
    except OSError as err:
        log.error("metrics endpoint not started port=%s error=%r", port, str(err))
        return None
    log.info("metrics endpoint up port=%s service=%s", port, service)
    return server


class LatencyHistogram:
    """Latencies (ms) counted per upper bound, shown in a status as the metrics' histogram shape."""

    def __init__(self, buckets_ms: tuple[float, ...]):
        self.buckets_ms = tuple(buckets_ms)
        self.counts = [0] * (len(self.buckets_ms) + 1)  # per bucket, the last one past the largest
        self.sum_ms = 0.0

    def book(self, ms: float) -> None:
        self.counts[bisect.bisect_left(self.buckets_ms, ms)] += 1
        self.sum_ms += ms

    def as_status(self) -> dict:
        """Cumulative counts per upper bound (``"+Inf"`` last), sum and count."""
        cum, buckets = 0, {}
        for le, n in zip((*map(str, self.buckets_ms), "+Inf"), self.counts):
            cum += n
            buckets[le] = cum
        return {"histogram": True, "buckets": buckets, "sum": round(self.sum_ms, 3), "count": cum}
