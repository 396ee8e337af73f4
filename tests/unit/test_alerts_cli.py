"""Alerts CLI pieces: durations, filters, the history/live merge, the table."""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import Alert
from services.alerts_cli import (
    AlertFilter,
    AlertMerger,
    AlertTable,
    parse_duration_s,
    parse_polygon,
)


def _alert(i: int, label="quadrotor", conf=0.8, p=(0.0, 0.0, 50.0), event="update", published=None) -> Alert:
    return Alert(site="demo", alert_id=i, track_id=i % 3, event=event, stamp_ns=10**18, published_ns=published or 10**18 + i,
                 p_enu_m=None if p is None else list(p), label=label, confidence=conf,
                 class_scores={label: conf} if label != "unknown" else {}, rule="max", sensors=["c1"])


def test_durations():
    assert parse_duration_s("10m") == 600
    assert parse_duration_s("90") == 90 and parse_duration_s("1.5h") == 5400 and parse_duration_s("2d") == 172800
    for bad in ("", "m", "10x", "-5m"):
        with pytest.raises(ValueError):
            parse_duration_s(bad)


def test_polygon_and_radius_filters():
    square = parse_polygon("0,0 10,0 10,10 0,10")
    f = AlertFilter(polygon_enu_m=square)
    assert f(_alert(1, p=(5, 5, 40))) and not f(_alert(2, p=(15, 5, 40))) and not f(_alert(3, p=None))
    concave = parse_polygon("0,0;10,0;10,10;5,3;0,10")
    g = AlertFilter(polygon_enu_m=concave)
    assert g(_alert(1, p=(2, 2, 0))) and not g(_alert(2, p=(5, 8, 0)))
    r = AlertFilter(within_enu_m=(100.0, 50.0, 10.0))
    assert r(_alert(1, p=(105, 55, 99))) and not r(_alert(2, p=(111, 50, 0)))
    with pytest.raises(ValueError):
        parse_polygon("0,0 1,1")


def test_label_and_confidence_filters():
    f = AlertFilter(labels=frozenset({"bird", "helicopter"}), min_confidence=0.6)
    assert f(_alert(1, "bird", 0.7)) and not f(_alert(2, "quadrotor", 0.9)) and not f(_alert(3, "bird", 0.5))


def test_merge_history_then_live_no_duplicates_no_gap():
    m = AlertMerger(replaying=True)
    assert m.live(_alert(5)) == [] and m.live(_alert(6)) == []  # buffered while history is queried
    out = m.history([_alert(i) for i in (3, 1, 2, 4, 5)])  # overlaps the buffer on 5
    assert [a.alert_id for a in out] == [1, 2, 3, 4, 5, 6]
    assert m.live(_alert(6)) == []
    assert [a.alert_id for a in m.live(_alert(7))] == [7]
    direct = AlertMerger(replaying=False)
    assert [a.alert_id for a in direct.live(_alert(1))] == [1]


def test_table_keeps_latest_per_track_and_flags_new():
    t = AlertTable(keep_lost_s=1.0)
    t.update(_alert(0, event="new"), 0.0)
    t.update(_alert(3, event="update", p=(1.0, 2.0, 3.0)), 0.1)  # same track 0, newer
    t.update(_alert(1, event="new", p=None), 0.1)
    lines = t.lines(0.2)
    assert len(lines) == 3 and "tracking" in lines[1] and "1.0" in lines[1]
    assert "NEW" in lines[2] and "ray only" in lines[2]
    t.update(_alert(4, event="lost"), 0.2)
    assert len(t.lines(5.0)) == 2  # lost row dropped after keep_lost_s
    assert np.isfinite(len(t.HEADER))


def test_duration_takes_the_same_units_as_since(capsys):
    import argparse

    from services.alerts_cli import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args(["--duration", "5m", "--site-name", "demo"]).duration == "5m"  # no argparse error
    assert run(p.parse_args(["--duration", "5x", "--site-name", "demo", "--connect", "tcp/127.0.0.1:9"])) == 2
    assert "not a duration: '5x'" in capsys.readouterr().err


def test_zone_and_severity_filters_and_the_table_shows_them_in_colour_only_when_asked():
    inside = _alert(1, event="zone_dwell").model_copy(update={"zone": "stadium", "zones": ["stadium"],
                                                              "severity": "critical", "zone_rule": "uav-loiter"})
    exit_ = _alert(2, event="zone_exit").model_copy(update={"zone": "stadium", "severity": "info"})
    other = _alert(3).model_copy(update={"zones": ["hospital"], "severity": "warning"})
    old = _alert(4)  # a version-2 alert: no severity, no zones
    f = AlertFilter(zones=frozenset({"stadium"}))
    assert f(inside) and f(exit_) and not f(other) and not f(old)
    s = AlertFilter(min_severity="warning")
    assert s(inside) and s(other) and not s(exit_) and not s(old)
    assert AlertFilter()(old)
    plain, coloured = AlertTable(), AlertTable(colour=True)
    for t in (plain, coloured):
        t.update(inside, 0.0)
    row = plain.lines(0.0)[1]
    assert "critical" in row and "stadium" in row and "IN stadium (uav-loiter)" in row and "\x1b[" not in row
    assert coloured.lines(0.0)[1].startswith("\x1b[1;31m") and coloured.lines(0.0)[1].endswith("\x1b[0m")
