from services.ops.metrics import flatten_status


def test_flatten_status_numbers_maps_and_lists():
    flat = flatten_status({"uptime_s": 3.5, "rejected": {"malformed": 2, "late": 1, "note": "x"}, "ok": True,
                           "sensors_offline": ["a", "b"], "site": "demo"})
    assert flat["uavfuse_uptime_s"] == {None: 3.5}
    assert flat["uavfuse_rejected"] == {"malformed": 2.0, "late": 1.0}
    assert flat["uavfuse_ok"] == {None: 1.0}
    assert flat["uavfuse_sensors_offline_count"] == {None: 2.0}
    assert "uavfuse_site" not in flat


def test_growing_fields_are_counters_and_the_rest_gauges():
    from services.ops.metrics import counter_metrics

    flat = flatten_status({"uptime_s": 3.5, "rejected": {"malformed": 2}, "rejected_total": 2, "dwells": 9,
                           "rates": {"messages_per_s": 4.0}, "counters": {"messages": 7}})
    assert counter_metrics(flat) == {"uavfuse_rejected", "uavfuse_rejected_total", "uavfuse_dwells",
                                     "uavfuse_counters"}


def test_alert_latency_is_a_prometheus_histogram(tmp_path):
    import time
    import urllib.request

    from common.config import load_site
    from services.fusion.engine import build_engine
    from services.fusion.history import AlertHistory
    from services.fusion.service import FusionService
    from services.ops.metrics import start_metrics_endpoint
    from tests.conftest import SITES, free_port

    site = load_site(SITES / "demo.toml")
    svc = FusionService(site, build_engine(site), AlertHistory(str(tmp_path / "h.sqlite")))
    for ms in (20.0, 60.0, 60.0, 140.0, 4000.0):
        svc.book_latency(ms)
    h = svc.latency_histogram()
    assert h["buckets"]["25"] == 1 and h["buckets"]["100"] == 3 and h["buckets"]["150"] == 4
    assert h["buckets"]["+Inf"] == h["count"] == 5 and h["sum"] == 4280.0
    port = free_port()
    server = start_metrics_endpoint(port, "fusion", lambda: {"alert_latency_ms": h, "uptime_s": 1.0}, "127.0.0.1")
    try:
        time.sleep(0.2)
        text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
    finally:
        server.shutdown()
    assert "# TYPE uavfuse_alert_latency_ms histogram" in text
    assert 'uavfuse_alert_latency_ms_bucket{le="100",service="fusion"} 3.0' in text, text
    assert 'uavfuse_alert_latency_ms_count{service="fusion"} 5.0' in text
