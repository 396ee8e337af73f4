"""Optional Prometheus metrics endpoint for a service (``--metrics-port``; off by default).

The service's own status snapshot (the same dict its status queryable serves) is exported
on each scrape: every number becomes a gauge ``uavfuse_<name>`` labelled with the service,
and every mapping of numbers (e.g. ``rejected`` by reason) a gauge with a ``key`` label.
Nothing is computed twice and nothing runs unless scraped.
"""

from __future__ import annotations

import logging
import re
from typing import Callable

__all__ = ["start_metrics_endpoint", "flatten_status"]

log = logging.getLogger("uavfuse.metrics")
_NAME = re.compile(r"[^a-zA-Z0-9_]")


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


def start_metrics_endpoint(port: int, service: str, status_fn: Callable[[], dict], addr: str = "0.0.0.0"):
    """Serve ``status_fn()`` as Prometheus gauges on ``http://addr:port/metrics``.

    Returns the server (``.shutdown()`` to stop) or None when the port cannot be bound
    (logged; the service runs on without metrics).
    """
    from prometheus_client import CollectorRegistry, start_http_server
    from prometheus_client.core import GaugeMetricFamily

    class _StatusCollector:
        def collect(self):
            try:
                flat = flatten_status(status_fn())
            except Exception as err:  # a scrape must never hurt the service
                log.warning("metrics snapshot failed: %s", err)
                return
            for name, values in sorted(flat.items()):
                labelled = any(k is not None for k in values)
                g = GaugeMetricFamily(name, f"uavfuse status field {name}",
                                      labels=["service", "key"] if labelled else ["service"])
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
