"""``[[zones]]`` and ``[[allow]]`` in the site file: strict, every problem at its field path."""

from __future__ import annotations

import copy
import datetime as dt
from pathlib import Path

import pytest

from common.config import ConfigError, load_site, load_toml, validate_site
from common.zones_config import Schedule

DEMO = Path(__file__).resolve().parents[2] / "deploy" / "sites" / "demo.toml"


def _demo() -> dict:
    return copy.deepcopy(load_toml(DEMO))


def _problems(data: dict) -> dict[str, str]:
    with pytest.raises(ConfigError) as e:
        validate_site(data, "site")
    return dict(e.value.problems)


def test_the_demo_site_has_an_enu_zone_a_wgs84_zone_and_an_allow_entry():
    site = load_site(DEMO)
    assert [z.name for z in site.zones] == ["stadium", "hospital"]
    assert site.zones[0].polygon_enu_m and site.zones[1].polygon_wgs84_deg
    assert site.zones[0].rules[1].min_inside_s == 5.0 and site.zones[0].rules[1].severity == "critical"
    assert site.allow[0].zones == ["stadium", "hospital"]


@pytest.mark.parametrize("path,value,where,why", [
    (("zones", 0, "ceiling_m"), -5.0, "zones.0", "ceiling_m"),
    (("zones", 0, "polygon_enu_m"), [[0, 0], [10, 0], [20, 0]], "zones.0", "no area"),
    (("zones", 0, "polygon_enu_m"), [[0, 0], [10, 10], [10, 0], [0, 10]], "zones.0", "edges cross"),
    (("zones", 0, "polygon_wgs84_deg"), [[51.5, -0.1], [51.6, -0.1], [51.6, 0.0]], "zones.0", "exactly one"),
    (("zones", 0, "rules", 0, "severity"), "loud", "zones.0.rules.0.severity", "info"),
    (("zones", 0, "rules", 0, "speed_mps"), [10.0, 2.0], "zones.0.rules.0", "speed_mps"),
    (("zones", 0, "rules", 0, "classes"), ["drone"], "zones.0.rules.0.classes.0", ""),
    (("zones", 0, "p_exit"), 0.9, "zones.0", "p_exit"),
    (("zones", 0, "schedule"), [{"timezone": "Mars/Olympus"}], "zones.0.schedule.0.timezone", "unknown time zone"),
    (("zones", 0, "schedule"), [{"start": "25:00"}], "zones.0.schedule.0.start", ""),
    (("zones", 0, "reference"), "nowhere", "zones.0.reference", "rooftop id"),
    (("zones", 1, "name"), "stadium", "zones.1.name", "duplicate zone name"),
    (("allow", 0, "zones"), ["stadium", "moon"], "allow.0.zones.1", "unknown zone 'moon'"),
    (("allow", 0, "schedule"), [], "allow.0", "needs a window"),
    (("zones", 0, "floor"), 1.0, "zones.0.floor", "unknown field"),
])
def test_zone_problems_are_reported_at_their_field_path(path, value, where, why):
    data = _demo()
    node = data
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    probs = _problems(data)
    assert where in probs, probs
    assert why in probs[where]


def test_every_zone_problem_is_reported_in_one_pass():
    data = _demo()
    data["zones"][0]["rules"][0]["severity"] = "loud"
    data["allow"][0]["zones"] = ["moon"]
    data["cameras"][0]["hfov_deg"] = 500.0
    assert {"zones.0.rules.0.severity", "allow.0.zones.0", "cameras.0.hfov_deg"} <= set(_problems(data))


def test_allow_windows_need_offsets_and_order():
    data = _demo()
    data["allow"][0].update({"from": dt.datetime(2026, 5, 1, 9), "until": dt.datetime(2026, 5, 1, 10)})
    assert "offset" in _problems(data)["allow.0"]
    utc = dt.UTC
    data["allow"][0].update({"from": dt.datetime(2026, 5, 1, 10, tzinfo=utc), "until": dt.datetime(2026, 5, 1, 9, tzinfo=utc)})
    assert "after" in _problems(data)["allow.0"]
    data["allow"][0].update({"until": dt.datetime(2026, 5, 1, 11, tzinfo=utc), "schedule": []})
    entry = validate_site(data).allow[0]
    t = int(dt.datetime(2026, 5, 1, 10, 30, tzinfo=utc).timestamp() * 1e9)
    assert entry.active(t) and not entry.active(t + 3600 * 10**9)


def test_a_schedule_covers_its_days_and_hours_also_past_midnight():
    def ns(y, mo, d, h, mi=0):
        return int(dt.datetime(y, mo, d, h, mi, tzinfo=dt.UTC).timestamp() * 1e9)

    weekdays = Schedule(days=["mon", "tue", "wed", "thu", "fri"], start="08:00", end="18:00")
    assert weekdays.active(ns(2026, 12, 21, 9)) and not weekdays.active(ns(2026, 12, 20, 9))  # Mon yes, Sun no
    assert not weekdays.active(ns(2026, 12, 21, 18))
    night = Schedule(days=["fri"], start="22:00", end="02:00")
    assert night.active(ns(2026, 12, 25, 23)) and night.active(ns(2026, 12, 26, 1))  # Fri 23:00, Sat 01:00
    assert not night.active(ns(2026, 12, 26, 23))
    london = Schedule(start="09:00", end="10:00", timezone="Europe/London")
    assert london.active(ns(2026, 7, 1, 8, 30)) and not london.active(ns(2026, 7, 1, 9, 30))  # BST: UTC+1
