"""City ids: an object keeps the id the picture showed first when shard tracks of it are linked."""

from __future__ import annotations

import numpy as np

from common.messages import FusedTrack
from services.city.city_ids import CityIds
from services.city.merge import merge_tracks

S = 10**9


def _ft(tid, x):
    return FusedTrack(track_id=tid, stamp_ns=1, p_enu_m=[x, 0.0, 50.0], cov_enu_m2=(4.0 * np.eye(3)).ravel().tolist(),
                      label="quadrotor", class_scores={}, rule="max", sensors=["s1"], state="confirmed")


def _picture(ids, lists, t_ns):
    members = {}
    out, _ = merge_tracks(lists, lambda p: "w" if p[0] < 750 else "e", 16.3, 0.0, members)
    return [t.track_id for t in ids.apply(out, members, t_ns)]


def test_a_crossing_keeps_the_first_shown_id_through_the_merge_and_after_the_first_copy_drops():
    ids = CityIds()
    assert _picture(ids, {"w": [_ft(7, 700)], "e": []}, 0) == [7]
    # east starts its own track of the object past the border: the merge alone would show 3 (east owns x >= 750)
    assert _picture(ids, {"w": [_ft(7, 752)], "e": [_ft(3, 753)]}, 1 * S) == [7]
    assert _picture(ids, {"w": [], "e": [_ft(3, 760)]}, 2 * S) == [7]           # west's copy gone: still 7
    assert _picture(ids, {"w": [_ft(7, 761)], "e": [_ft(3, 762)]}, 3 * S) == [7]  # back in turn: no flicker
    assert ids.relinked == 1 and ids.city_id(3) == 7


def test_separate_objects_keep_their_own_ids_and_never_share_one():
    ids = CityIds()
    assert _picture(ids, {"w": [_ft(1, 100)], "e": [_ft(2, 1000)]}, 0) == [1, 2]
    ids.city_of[2] = 1          # a stale link (say, two objects once within the gate)
    assert sorted(_picture(ids, {"w": [_ft(1, 110)], "e": [_ft(2, 1010)]}, S)) == [1, 2]


def test_an_id_unseen_for_forget_s_is_forgotten():
    ids = CityIds(forget_s=5.0)
    assert _picture(ids, {"w": [_ft(7, 752)], "e": [_ft(3, 753)]}, 0) == [3]   # both new: the merge's pick
    assert ids.city_id(7) == 3
    _picture(ids, {"w": [], "e": []}, 6 * S)
    assert ids.city_id(7) == 7 and not ids.first_ns
