from services.metrics import flatten_status


def test_flatten_status_numbers_maps_and_lists():
    flat = flatten_status({"uptime_s": 3.5, "rejected": {"malformed": 2, "late": 1, "note": "x"}, "ok": True,
                           "sensors_offline": ["a", "b"], "site": "demo"})
    assert flat["uavfuse_uptime_s"] == {None: 3.5}
    assert flat["uavfuse_rejected"] == {"malformed": 2.0, "late": 1.0}
    assert flat["uavfuse_ok"] == {None: 1.0}
    assert flat["uavfuse_sensors_offline_count"] == {None: 2.0}
    assert "uavfuse_site" not in flat


def test_growing_fields_are_counters_and_the_rest_gauges():
    from services.metrics import counter_metrics

    flat = flatten_status({"uptime_s": 3.5, "rejected": {"malformed": 2}, "rejected_total": 2, "dwells": 9,
                           "rates": {"messages_per_s": 4.0}, "counters": {"messages": 7}})
    assert counter_metrics(flat) == {"uavfuse_rejected", "uavfuse_rejected_total", "uavfuse_dwells",
                                     "uavfuse_counters"}
