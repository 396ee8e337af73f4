"""Track state export/import, the reconcile and take-over rules, covariance intersection, the merge."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.config import load_site
from common.messages import FusedTrack
from services.city.handover import Handover, covariance_intersection
from services.city.merge import merge_tracks
from services.fusion.engine import build_engine
from services.fusion.track import CONFIRMED, Track

SITE = Path(__file__).resolve().parents[2] / "deploy" / "sites" / "demo.toml"
Q = 4.0


@pytest.fixture(scope="module")
def site():
    return load_site(SITE)


def _tracker(site, first_id):
    return build_engine(site, SITE.parent, first_track_id=first_id).tracker


def _track(tracker, p, first_ns, stamp_ns=10**18, label_scores=None):
    tr = tracker._new_track(stamp_ns, p, 4.0 * np.eye(3))
    tr.first_ns, tr.state, tr.ranged, tr.x[3:] = first_ns, CONFIRMED, True, [10.0, 0.0, 0.0]
    tr.belief.update(np.array(label_scores or [0.05, 0.85, 0.05, 0.05]), stamp_ns)
    return tr


def test_export_import_round_trip_keeps_state_belief_and_alert_state(site):
    a = _tracker(site, 100)
    tr = _track(a, [50.0, 60.0, 70.0], 10**18 - 5 * 10**9)
    tr.alerted, tr.last_alert_ns, tr.last_alert_label = True, 10**18 - 10**9, "quadrotor"
    back = Track.from_state(tr.export_state(), _tracker(site, 900).new_belief())
    assert back.track_id == tr.track_id and back.state == CONFIRMED and back.alerted
    assert np.allclose(back.x, tr.x) and np.allclose(back.P, tr.P)
    assert back.belief.label == tr.belief.label and np.allclose(back.belief.belief, tr.belief.belief)
    assert (back.last_alert_ns, back.last_alert_label, back.first_ns) == (tr.last_alert_ns, "quadrotor", tr.first_ns)
    bad = tr.export_state() | {"x": [float("nan")] * 6}
    with pytest.raises(ValueError):
        Track.from_state(bad, a.new_belief())


def test_the_younger_copy_takes_the_older_id_and_its_alert_history(site):
    a, b = _tracker(site, 1000), _tracker(site, 2000)
    old = _track(a, [100.0, 50.0, 60.0], first_ns=10**18 - 8 * 10**9)
    old.alerted, old.last_alert_ns = True, 10**18 - 5 * 10**8
    young = _track(b, [100.8, 49.5, 60.3], first_ns=10**18 - 10**9)
    far = _track(b, [400.0, 300.0, 60.0], first_ns=10**18 - 10**9)
    hb, ha = Handover(b, 16.3, Q), Handover(a, 16.3, Q)
    assert ha.reconcile([young.export_state(), far.export_state()]) == []   # the older side keeps its id
    assert hb.reconcile([old.export_state()]) == [(2000, 1000)]
    assert young.track_id == 1000 and young.alerted and young.last_alert_ns == old.last_alert_ns
    assert young.first_ns == old.first_ns and far.track_id == 2001
    assert hb.reconcile([old.export_state()]) == []                        # idempotent


def test_take_over_continues_the_gone_shards_ids(site):
    gone, heir = _tracker(site, 5000), _tracker(site, 7000)
    t1 = _track(gone, [10.0, 10.0, 50.0], 10**18 - 3 * 10**9)
    t2 = _track(gone, [300.0, 10.0, 50.0], 10**18 - 3 * 10**9)
    local = _track(heir, [300.5, 10.2, 50.0], 10**18 - 5 * 10**9)  # older, but the city showed 5001
    got = Handover(heir, 16.3, Q).take_over([t1.export_state(), t2.export_state()])
    assert sorted(got) == [5000, 5001]
    assert sorted(t.track_id for t in heir.tracks) == [5000, 5001] and local.track_id == 5001


def test_covariance_intersection_is_consistent_and_no_worse_than_either():
    rng = np.random.default_rng(3)
    for _ in range(20):
        A = rng.normal(size=(3, 3))
        B = rng.normal(size=(3, 3))
        Pa, Pb = A @ A.T + 0.5 * np.eye(3), B @ B.T + 0.5 * np.eye(3)
        _x, P = covariance_intersection(np.zeros(3), Pa, np.ones(3), Pb)
        assert np.trace(P) <= min(np.trace(Pa), np.trace(Pb)) + 1e-9
        assert np.all(np.linalg.eigvalsh(P) > 0)


def _ft(tid, p, state="confirmed", sigma_m=2.0):
    return FusedTrack(track_id=tid, stamp_ns=1, p_enu_m=list(p), cov_enu_m2=(sigma_m**2 * np.eye(3)).ravel().tolist(),
                      label="quadrotor", class_scores={}, rule="max", sensors=["s1"], state=state)


def test_merge_unions_disjoint_lists_and_fuses_one_object_once():
    owner = lambda p: "w" if p[0] < 750 else "e"
    out, st = merge_tracks({"w": [_ft(1, [100, 0, 50])], "e": [_ft(2, [1000, 0, 50])]}, owner, 16.3)
    assert [t.track_id for t in out] == [1, 2] and st.border_merges == 0
    out, st = merge_tracks({"w": [_ft(1, [749, 0, 50])], "e": [_ft(1, [751, 0, 50])]}, owner, 16.3)
    assert len(out) == 1 and st.same_id_fused == 1 and 749 < out[0].p_enu_m[0] < 751
    out, st = merge_tracks({"w": [_ft(7, [748, 0, 50])], "e": [_ft(3, [752, 0, 50])]}, owner, 16.3)
    assert [t.track_id for t in out] == [3] and st.border_merges == 1   # e owns x = 750 (fused position)


def test_two_shard_cores_exchange_state_and_count_bad_ones():
    from common.city_config import load_city
    from services.city.shard_core import ShardCore

    city = load_city(SITE.parent / "city-small.toml")
    w, e = ShardCore(city, "shard-west", now_s=0), ShardCore(city, "shard-east", now_s=0)
    for c in (w, e):
        c.set_live({"shard-west", "shard-east"}, 0)
    assert w.owned.isdisjoint(e.owned) and len(w.owned | e.owned) == 12
    _track(w.engine.tracker, [700.0, 500.0, 80.0], 10**18)
    e.on_state(w.state_message(10**18), 10**18)
    got = e.peers.fresh(10**18, 1.0)
    assert [(s, t["id"]) for s, t in got] == [("shard-west", w.engine.tracker.tracks[0].track_id)]
    e.on_state(b"\x93garbage", 10**18)
    assert e.svc.rejects.as_dict().get("bad_state") == 1
    assert len(w.wanted_keys()) < len(city.site.cameras) + len(city.site.radars)


def test_a_second_local_copy_of_a_handed_over_track_is_dropped(site):
    a, b = _tracker(site, 1000), _tracker(site, 2000)
    old = _track(a, [100.0, 50.0, 60.0], first_ns=10**18 - 8 * 10**9)
    first = _track(b, [100.5, 50.0, 60.0], first_ns=10**18 - 10**9)
    second = _track(b, [99.5, 50.4, 60.0], first_ns=10**18 - 10**9)
    hb = Handover(b, 16.3, Q, floor_m=2.0)
    hb.reconcile([old.export_state()])   # the nearer copy takes the id ...
    hb.reconcile([old.export_state()])   # ... and, next window, the other one goes
    assert [t.track_id for t in b.tracks] == [1000] and hb.dropped == 1
    assert {first.track_id, second.track_id} >= {1000}
    _, removed = b.maintain(10**18)
    assert len(removed) == 1 and removed[0].track_id in (2000, 2001)


def test_the_owners_id_wins_over_age(site):
    a, b = _tracker(site, 1000), _tracker(site, 2000)
    owned = _track(a, [100.0, 50.0, 60.0], first_ns=10**18 - 10**9)          # young, but in a's cells
    older = _track(b, [100.6, 50.2, 60.0], first_ns=10**18 - 9 * 10**9)      # b's margin copy
    hb, ha = Handover(b, 16.3, Q, floor_m=2.0), Handover(a, 16.3, Q, floor_m=2.0)
    assert ha.reconcile([older.export_state()], peer_owned=set(), local_owned={1000}) == []
    assert hb.reconcile([owned.export_state()], peer_owned={1000}, local_owned=set()) == [(2000, 1000)]
    assert older.track_id == 1000 and older.first_ns == 10**18 - 9 * 10**9   # the age stays with the object


def test_merge_compares_two_shards_tracks_at_one_moment():
    """Shards publish their lists at different moments: one object moving at 20 m/s, seen by the
    west shard 0.2 s before the east shard, is 4 m apart at the two stamps (sigma 0.5 m each)."""
    owner = lambda p: "w" if p[0] < 750 else "e"

    def moving(tid, x, stamp_ns):
        t = _ft(tid, [x, 0, 50], sigma_m=0.5)
        return t.model_copy(update={"stamp_ns": stamp_ns, "v_enu_mps": [20.0, 0.0, 0.0]})

    west, east = moving(7, 746.0, 10**9), moving(3, 750.0, 10**9 + 200_000_000)
    out, st = merge_tracks({"w": [west], "e": [east]}, owner, 16.3)
    assert len(out) == 1 and st.border_merges == 1 and abs(out[0].p_enu_m[0] - 750.0) < 0.5
    still = west.model_copy(update={"v_enu_mps": [0.0, 0.0, 0.0]})   # a hovering one 4 m off: two objects
    out, st = merge_tracks({"w": [still], "e": [east]}, owner, 16.3)
    assert len(out) == 2 and st.border_merges == 0
