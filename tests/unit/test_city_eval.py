"""City run scoring: border crossings keep or change id, take-over continuity, duplicate episodes."""

from __future__ import annotations

from services.city.city_eval import border_crossings, duplicates, takeover_continuity


def _series(t_cross: float):
    """One target crossing from a west cell to an east cell at ``t_cross``."""
    return {0: [(t / 10, "c0-0" if t / 10 < t_cross else "c1-0", "w" if t / 10 < t_cross else "e") for t in range(100)]}


def test_a_crossing_keeps_its_id_only_if_every_list_after_it_agrees():
    steady = [(t / 10, {0: 7}, {0: 1}) for t in range(100)]
    assert border_crossings(steady, _series(5.0))["kept_id"] == 1
    flicker = [(t / 10, {0: 9 if 52 <= t <= 53 else 7}, {0: 1}) for t in range(100)]
    got = border_crossings(flicker, _series(5.0))
    assert (got["kept_id"], got["changed_id"]) == (0, 1) and got["changed_examples"][0]["ids_after"] == [7, 9]
    gap = [(t / 10, {} if t >= 45 else {0: 7}, {}) for t in range(100)]
    assert border_crossings(gap, _series(5.0))["untracked"] == 1


def test_takeover_continuity_and_duplicate_episodes():
    lists = [(t / 10, {0: 7, 1: 8 if t < 50 else 11}, {0: 2 if 20 <= t < 35 else 1, 1: 1}) for t in range(100)]
    got = takeover_continuity(lists, [0, 1], 5.0)
    assert (got["kept_id"], got["changed_id"]) == (1, 1)
    d = duplicates(lists, dup_min_s=1.0)
    assert d["episodes"] == 1 and d["over_min"] == 1 and abs(d["longest_s"] - 1.4) < 1e-9  # first to last list with two tracks


def test_two_targets_passing_close_each_with_its_own_track_are_no_duplicate():
    import numpy as np

    from common.messages import FusedTrack, TrackList
    from services.city.city_eval import assign_lists

    def tl(stamp_ns, pos):
        return TrackList(site="city", stamp_ns=stamp_ns, tracks=[
            FusedTrack(track_id=i + 1, stamp_ns=stamp_ns, label="quadrotor", class_scores={}, rule="max", state="confirmed",
                       p_enu_m=p, sensors=["cam-a"]) for i, p in enumerate(pos)])

    truth = np.array([[0.0, 0.0, 50.0], [10.0, 0.0, 50.0]])  # 10 m apart: within each other's 25 m gate
    own = assign_lists([(0, tl(1, [[0.5, 0.0, 50.0], [9.5, 0.0, 50.0]]))], lambda ns: truth)
    assert own[0][2] == {0: 1, 1: 1}
    doubled = assign_lists([(0, tl(1, [[0.5, 0.0, 50.0], [-1.0, 0.0, 50.0], [9.5, 0.0, 50.0]]))], lambda ns: truth)
    assert doubled[0][2] == {0: 2, 1: 1}
