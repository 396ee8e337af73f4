"""Fusion's stored track lists: one a period, expired after the keep time, queried per step."""

from __future__ import annotations

import pytest

from services.fusion import track_history as th
from services.fusion.track_history import TrackHistory, parse_track_history_parameters

S = 1_000_000_000


def filled(tmp_path, period_s=1.0, keep_s=3600.0, every_ns=S // 10, n=100):
    h = TrackHistory(tmp_path / "h.sqlite", period_s, keep_s)
    stored = [t for t in range(0, n * every_ns, every_ns) if h.offer(t, 1, f"list {t}".encode())]
    return h, stored


def test_one_list_per_period_is_kept(tmp_path):
    h, stored = filled(tmp_path)  # 10 Hz for 10 s
    assert stored == [k * S for k in range(10)]
    assert h.count() == 10 and h.stored == 10
    assert h.query() == [(t, f"list {t}".encode()) for t in stored]


def test_a_restart_continues_the_period_from_the_newest_stored_list(tmp_path):
    h, _ = filled(tmp_path, n=15)  # 0 .. 1.4 s: stored 0 and 1 s
    h.close()
    again = TrackHistory(tmp_path / "h.sqlite")
    assert not again.offer(int(1.5 * S), 1, b"x") and again.offer(2 * S, 1, b"y")
    assert [t for t, _ in again.query()] == [0, S, 2 * S]


def test_the_query_filters_on_time_and_takes_the_first_list_of_each_step(tmp_path):
    h, _ = filled(tmp_path, n=100)
    assert [t for t, _ in h.query(since_ns=2 * S, until_ns=5 * S)] == [2 * S, 3 * S, 4 * S]
    assert [t for t, _ in h.query(step_ns=3 * S)] == [0, 3 * S, 6 * S, 9 * S]
    assert [t for t, _ in h.query(since_ns=S, step_ns=3 * S, limit=2)] == [S, 3 * S]


def test_expired_lists_are_deleted_as_new_ones_come(tmp_path, monkeypatch):
    monkeypatch.setattr(th, "PRUNE_EVERY", 5)
    h, _ = filled(tmp_path, keep_s=3.0, every_ns=S, n=20)
    times = [t for t, _ in h.query()]
    assert times[-1] == 19 * S and times[0] >= 19 * S - 3 * S - 5 * S  # at most PRUNE_EVERY past the keep time
    assert len(times) < 20


@pytest.mark.parametrize("bad", [(0.0, 10.0), (1.0, 0.0), (-1.0, 10.0)])
def test_a_period_or_keep_time_that_is_not_positive_is_refused(tmp_path, bad):
    with pytest.raises(ValueError):
        TrackHistory(tmp_path / "h.sqlite", *bad)


def test_parameters_are_parsed_and_garbage_refused():
    assert parse_track_history_parameters("since_ns=5;until_ns=9&step_ns=2;limit=3") == {
        "since_ns": 5, "until_ns": 9, "step_ns": 2, "limit": 3}
    assert parse_track_history_parameters("") == {}
    for bad in ("label=bird", "since_ns=soon", "step_ns=0", "limit=-1", "step_ns"):
        with pytest.raises(ValueError):
            parse_track_history_parameters(bad)


def test_the_site_setting_is_validated():
    from common.config import FusionSettings

    f = FusionSettings()
    assert f.track_history_period_s == 1.0 and f.track_history_keep_h == 6.0
    assert FusionSettings(track_history_period_s=0).track_history_period_s == 0
    for bad in ({"track_history_period_s": -1}, {"track_history_keep_h": 0}, {"track_history_keep_h": 1000}):
        with pytest.raises(ValueError):
            FusionSettings(**bad)


def test_an_answer_over_the_byte_budget_is_thinned_to_every_kth_list(tmp_path):
    h = TrackHistory(tmp_path / "h.sqlite")
    for k in range(20):
        h.offer(k * S, 1, bytes(1000))
    assert [t for t, _ in h.query(max_bytes=5000)] == [k * S for k in range(0, 20, 4)]
    assert len(h.query(step_ns=2 * S, max_bytes=5000)) == 5  # 10 buckets of 1000 bytes, every 2nd
    assert len(h.query()) == 20


def test_queries_read_on_their_own_connection_while_lists_are_stored(tmp_path):
    h, _ = filled(tmp_path, n=50)
    assert h._rdb is not h._db  # a file store: WAL readers do not wait for the loop's writes
    with h._rlock:  # a query in progress does not hold up offer()
        assert h.offer(100 * S, 1, b"late")
    assert h.query(since_ns=100 * S) == [(100 * S, b"late")]
