"""The console's live picture (services/console/state.py) and site plan (site_plan.py)."""

from __future__ import annotations

import math

import pytest

from common.config import load_site
from common.messages import Alert, FusedTrack, TrackList
from services.console.site_plan import camera_range_m, radar_range_window_m, site_plan
from services.console.state import ConsoleState
from tests.conftest import SITES

S = 10**9


def track(tid: int, t_ns: int, e: float, state: str = "confirmed", label: str = "quadrotor") -> FusedTrack:
    return FusedTrack(track_id=tid, stamp_ns=t_ns, p_enu_m=[e, 2.0, 50.0], cov_enu_m2=[4.0, 1.0, 0, 1.0, 9.0, 0, 0, 0, 1],
                      v_enu_mps=[1.0, 0, 0], label=label, class_scores={label: 0.9}, rule="max", sensors=["a"],
                      state=state, belief={label: 0.8, "bird": 0.2})


def alert(aid: int, tid: int, t_ns: int, event: str = "new", **kw) -> Alert:
    return Alert(site="demo", alert_id=aid, track_id=tid, event=event, stamp_ns=t_ns, published_ns=t_ns + 1,
                 p_enu_m=[5.0, 6.0, 40.0], label="quadrotor", confidence=0.9, class_scores={"quadrotor": 0.9},
                 rule="max", sensors=["a", "b"], **kw)


def tracks(t_ns, *ts):
    return TrackList(site="demo", stamp_ns=t_ns, tracks=list(ts))


def test_tracks_get_trails_and_a_missing_track_is_lost_then_forgotten():
    st = ConsoleState(trail_s=2.0, fade_s=5.0)
    for k in range(5):
        out = st.on_tracks(tracks(k * S, track(1, k * S, float(k)), track(2, k * S, 0.0, state="tentative")), k * S)
        assert [r["id"] for r in out] == [1]  # tentative tracks are not drawn
    snap = st.snapshot(5 * S)["tracks"][0]
    assert [p[1] for p in snap["trail"]] == [2.0, 3.0, 4.0]  # the last 2 s
    assert snap["cov"] == [4.0, 1.0, 9.0] and snap["conf"] == 0.8 and snap["state"] == "confirmed"
    out = st.on_tracks(tracks(5 * S), 5 * S)  # no longer listed: lost (the page fades it)
    assert out[0]["state"] == "lost"
    assert st.expire(9 * S) == ([], []) and st.expire(11 * S) == ([], [1]) and not st.tracks


def test_a_track_nothing_mentions_any_more_is_lost_and_a_zone_event_does_not_revive_it():
    st = ConsoleState(fade_s=5.0, silent_s=3.0)
    st.on_tracks(tracks(0, track(1, 0, 0.0)), 0)
    assert st.expire(2 * S) == ([], [])
    lost, gone = st.expire(4 * S)  # fusion sends no track list once it has no tracks: silence is loss
    assert [r["id"] for r in lost] == [1] and lost[0]["state"] == "lost" and gone == []
    _, trk = st.on_alert(alert(5, 1, 4 * S, event="zone_exit", zone="stadium", severity="info", schema_version=3),
                         4 * S)
    assert trk is None and st.tracks[1].rec["state"] == "lost" and st.tracks[1].lost_ns == 4 * S
    assert st.expire(10 * S) == ([], [1])


def test_an_alert_draws_its_track_at_once_and_lost_fades_it():
    st = ConsoleState()
    rec, trk = st.on_alert(alert(7, 3, S, severity="critical", zones=["stadium"], schema_version=3), 2 * S)
    assert trk["id"] == 3 and trk["p"] == [5.0, 6.0, 40.0] and trk["state"] == "confirmed"
    assert rec["severity"] == "critical" and rec["zones"] == ["stadium"] and "zone" not in rec
    _, trk = st.on_alert(alert(8, 3, 2 * S, event="lost"), 3 * S)
    assert trk["state"] == "lost"
    assert [a["alert_id"] for a in st.snapshot(3 * S)["alerts"]] == [7, 8]


def test_an_ack_alert_marks_the_alert_it_acknowledges():
    st = ConsoleState()
    st.on_alert(alert(7, 3, S), S)
    st.on_alert(alert(9, 3, 2 * S, event="ack", about_alert_id=7, ack_by="alice", ack_note="seen", severity="info",
                      schema_version=3), 2 * S)
    first = st.snapshot(2 * S)["alerts"][0]
    assert first["acknowledged"]["by"] == "alice" and first["acknowledged"]["note"] == "seen"
    detail = st.track_detail(3)
    assert [a["alert_id"] for a in detail["alerts"]] == [9, 7]
    assert st.track_detail(99) is None


def test_an_older_record_does_not_move_the_track_back():
    st = ConsoleState()
    st.on_tracks(tracks(5 * S, track(1, 5 * S, 30.0)), 5 * S)
    # an ack alert carries the acknowledged alert's place and time (here 1 s, e = 5 m)
    _, trk = st.on_alert(alert(9, 1, S, event="ack", about_alert_id=7, ack_by="a", severity="info", schema_version=3),
                         6 * S)
    assert trk["p"] == [30.0, 2.0, 50.0] and trk["t_ns"] == 5 * S and trk["label"] == "quadrotor"
    assert [p[1] for p in st.tracks[1].trail] == [30.0]
    _, trk = st.on_alert(alert(10, 1, 2 * S, event="lost"), 6 * S)  # an older loss still loses it
    assert trk["state"] == "lost" and trk["p"] == [30.0, 2.0, 50.0]


def test_old_alerts_leave_the_list():
    st = ConsoleState(max_alerts=3)
    for k in range(5):
        st.on_alert(alert(k, 1, k * S), k * S)
    assert [a["alert_id"] for a in st.snapshot(5 * S)["alerts"]] == [2, 3, 4]


def test_the_demo_site_plan():
    site = load_site(SITES / "demo.toml")
    plan = site_plan(site)
    assert [r["id"] for r in plan["rooftops"]] == ["north", "west", "east"]
    near, far = radar_range_window_m(site.radar("west-radar"))
    assert near == 40.0 and far == pytest.approx(40.0 + 64 * 2.998, rel=1e-3)  # 3 m bins, 64 of them
    assert camera_range_m(site.camera("west-cam1")) == pytest.approx(0.5 * 640 / math.tan(math.radians(30)) / 4)
    zones = {z["name"]: z for z in plan["zones"]}
    assert zones["stadium"]["severity"] == "critical" and zones["stadium"]["polygon_enu_m"][0] == [55.0, 35.0]
    hosp = zones["hospital"]["polygon_enu_m"]  # WGS84 vertices in ENU metres: a ~60 x 65 m block north-east
    assert 140 < hosp[0][0] < 160 and 90 < hosp[0][1] < 110
    e0, n0, e1, n1 = plan["extent_enu_m"]
    assert e0 < 0 and e1 > 200 and n0 < 0 and n1 > 170


def test_map_tiles_are_optional_and_their_url_template_is_checked():
    from common.config import ConfigError, load_toml, validate_site

    assert site_plan(load_site(SITES / "demo.toml"))["tiles"] is None  # the plan alone
    data = load_toml(SITES / "demo.toml")
    data["console"] = {"tile_url": "https://tiles.example/{z}/{x}/{y}.png", "tile_attribution": "(c) example"}
    assert site_plan(validate_site(data))["tiles"] == {"max_zoom": 19, "attribution": "(c) example"}
    data["console"] = {"tile_url": "https://tiles.example/{z}/{x}.png"}
    with pytest.raises(ConfigError) as err:
        validate_site(data)
    assert "console.tile_url" in dict(err.value.problems)
