import pytest

from common import keys


def test_layout():
    assert keys.detections("demo", "west", "camera", "west-cam1") == "uavfuse/demo/west/camera/west-cam1/detections"
    assert keys.frames("demo", "east", "radar", "r1") == "uavfuse/demo/east/radar/r1/frames"
    assert keys.presence("demo", "east", "radar", "r1") == "uavfuse/demo/east/radar/r1"
    assert keys.fusion("demo", "alerts") == "uavfuse/demo/fusion/alerts"
    assert keys.all_detections("demo") == "uavfuse/demo/*/*/*/detections"
    assert keys.all_detections("demo", "radar") == "uavfuse/demo/*/radar/*/detections"


def test_parse_round_trip():
    k = keys.parse_sensor_key(keys.detections("demo", "west", "camera", "c1"))
    assert (k.site, k.rooftop, k.kind, k.sensor_id, k.topic) == ("demo", "west", "camera", "c1", "detections")
    assert keys.parse_sensor_key(keys.presence("demo", "west", "radar", "r")).topic is None


@pytest.mark.parametrize("bad", ["", "a/b", "x*", "$y", "a b", "#", "@admin", "z" * 33])
def test_bad_chunks_are_refused(bad):
    with pytest.raises(ValueError):
        keys.detections("demo", bad, "camera", "c")


@pytest.mark.parametrize("key", ["uavfuse/demo/fusion/alerts", "other/demo/w/camera/c/detections",
                                 "uavfuse/demo/w/lidar/c/detections", "uavfuse/demo/w/camera/c/junk",
                                 "uavfuse/demo/w/camera/c/detections/extra"])
def test_non_agent_keys_are_refused(key):
    with pytest.raises(ValueError):
        keys.parse_sensor_key(key)


def test_fusion_topics_are_closed():
    with pytest.raises(ValueError):
        keys.fusion("demo", "anything")


def test_the_router_status_key():
    from common import keys as k

    assert k.router("demo") == "uavfuse/demo/router/status"
