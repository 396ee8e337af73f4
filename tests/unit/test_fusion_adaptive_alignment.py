"""The time alignment's adaptive latency budget: learned arrival delays, silent sensors not waited out."""

from __future__ import annotations

import pytest

from services.fusion.alignment import DELAY_MARGIN_NS, PERIOD_SLACK, TimeAligner
from services.fusion.arrival_delays import ArrivalDelays

MS = 1_000_000
W = 100 * MS      # window and frame period
T0 = 1_000 * W    # a window start


def test_arrival_delays_quantile_after_min_samples_and_tracks_growing_delays():
    d = ArrivalDelays(quantile=0.9, depth=50, min_samples=10, refresh=5)
    for i in range(9):
        d.add("a", 10 * MS)
    assert d.quantile_ns("a") is None
    d.add("a", 10 * MS)
    assert d.quantile_ns("a") == 10 * MS
    for _ in range(50):  # the ring forgets the old delays
        d.add("a", 40 * MS)
    assert d.quantile_ns("a") == 40 * MS
    for i in range(50):
        d.add("b", i * MS)
    assert d.quantile_ns("b") == 44 * MS  # 0.9 of 0..49 ms, nearest rank
    assert d.quantiles_ns() == {"a": 40 * MS, "b": 44 * MS}
    with pytest.raises(ValueError):
        ArrivalDelays(quantile=0.0)


def feed(al: TimeAligner, sensors: dict[str, int], frames: range) -> None:
    """Each sensor stamps at every frame start and arrives ``delay`` later; release after each
    arrival. The last frame's window stays pending (nobody is done with it yet)."""
    for k in frames:
        stamp = T0 + k * W
        for s, delay in sorted(sensors.items(), key=lambda kv: kv[1]):
            al.add(s, stamp, s, arrival_ns=stamp + delay)
            al.release(stamp + delay, set(SENSORS))


SENSORS = {"cam": 20 * MS, "radar": 60 * MS}


def starts(windows) -> list[int]:
    return [(w.start_ns - T0) // W for w in windows]


def test_a_silent_sensor_holds_a_window_only_for_its_own_delay_quantile_not_the_allowance():
    al = TimeAligner(0.1, 0.3)
    feed(al, SENSORS, range(40))  # both learn their delays (cam 20 ms, radar 60 ms) and periods
    assert al.delays.quantile_ns("radar") == 60 * MS
    # the radar falls silent after frame 39; the camera keeps sending
    f40 = T0 + 40 * W
    al.add("cam", f40, "cam", arrival_ns=f40 + 20 * MS)
    assert al.release(f40 + 20 * MS, set(SENSORS)) == []  # radar's frame 40 may still come
    # due: newest stamp + its p99 stamp gap (100 ms) + its p99 delay (60 ms) + the margin = frame 40 + 65 ms
    assert al.gaps.quantile_ns("radar") == W
    due = T0 + 39 * W + W + 60 * MS + DELAY_MARGIN_NS
    assert al.release(due - MS, set(SENSORS)) == []
    assert starts(al.release(due + MS, set(SENSORS))) == [39]  # 66 ms after the window's end, not 300
    assert al.closed_early["radar"] == 1
    # every later window closes as soon as the camera is done with it
    f41 = f40 + W
    al.add("cam", f41, "cam", arrival_ns=f41 + 20 * MS)
    assert starts(al.release(f41 + 20 * MS, set(SENSORS))) == [40]
    assert al.closed_early["radar"] == 2


def test_a_sensor_within_its_learned_delay_is_waited_for_and_fused():
    al = TimeAligner(0.1, 0.3)
    feed(al, SENSORS, range(40))
    f40 = T0 + 40 * W
    al.add("cam", f40, "cam", arrival_ns=f40 + 20 * MS)
    assert al.release(f40 + 63 * MS, set(SENSORS)) == []  # the radar is slower than usual: still waited for
    assert al.add("radar", f40, "radar", arrival_ns=f40 + 64 * MS)
    assert starts(al.release(f40 + 64 * MS, set(SENSORS))) == [39]
    al.add("cam", f40 + W, "cam", arrival_ns=f40 + W + 20 * MS)
    assert al.release(f40 + W + 20 * MS, set(SENSORS)) == []  # the radar's frame 41 is due: waited for
    al.add("radar", f40 + W, "radar", arrival_ns=f40 + W + 60 * MS)
    got = al.release(f40 + W + 60 * MS, set(SENSORS))
    assert starts(got) == [40] and {it[1] for it in got[0].items} == {"cam", "radar"}
    assert al.closed_early["radar"] == 0 and al.late["radar"] == 0


def test_without_learned_delays_the_fixed_allowance_still_decides():
    al = TimeAligner(0.1, 0.3)
    for k in range(40):  # no arrival times given: nothing learned
        stamp = T0 + k * W
        al.add("cam", stamp, "cam")
        al.add("radar", stamp, "radar")
        al.release(stamp + 20 * MS, set(SENSORS))
    f40 = T0 + 40 * W
    al.add("cam", f40, "cam")
    assert al.release(f40 + 300 * MS - 1, set(SENSORS)) == []  # radar silent: the allowance is waited out
    assert starts(al.release(f40 + 300 * MS, set(SENSORS))) == [39]


def test_a_late_message_after_an_early_close_is_counted_late_and_raises_the_quantile():
    al = TimeAligner(0.1, 0.3, delays=ArrivalDelays(min_samples=5, refresh=1, quantile=1.0))
    feed(al, SENSORS, range(10))
    assert al.delays.quantile_ns("radar") == 60 * MS
    f10 = T0 + 10 * W
    al.add("cam", f10, "cam", arrival_ns=f10 + 20 * MS)
    assert starts(al.release(f10 + W, set(SENSORS))) == [9]
    al.add("cam", f10 + W, "cam", arrival_ns=f10 + W + 20 * MS)
    assert starts(al.release(f10 + W + 20 * MS, set(SENSORS))) == [10]
    assert al.add("radar", f10, "radar", arrival_ns=f10 + W + 30 * MS) is False  # its window is gone: late
    assert al.late["radar"] == 1
    assert al.delays.quantile_ns("radar") == 130 * MS  # the next windows wait for it longer


def test_before_the_stamp_spacing_is_learned_the_next_message_is_due_after_period_slack_periods():
    al = TimeAligner(0.1, 0.3, delays=ArrivalDelays(min_samples=3, refresh=1))
    al.gaps = ArrivalDelays(min_samples=1000)  # spacing never learned: the smoothed period decides
    feed(al, SENSORS, range(6))
    f6 = T0 + 6 * W
    al.add("cam", f6, "cam", arrival_ns=f6 + 20 * MS)
    due = int(T0 + 5 * W + PERIOD_SLACK * W + 60 * MS + DELAY_MARGIN_NS)
    assert al.release(due - MS, set(SENSORS)) == []
    assert starts(al.release(due + MS, set(SENSORS))) == [5]


def test_arrival_delays_low_quantile_is_the_shortest_recent_spacing():
    d = ArrivalDelays(quantile=0.99, depth=20, min_samples=5, refresh=1, low_quantile=0.0)
    for g in (70, 66, 68, 67, 69):
        d.add("r", g * MS)
    assert d.low_ns("r") == 66 * MS and d.quantile_ns("r") == 70 * MS
    assert ArrivalDelays().low_ns("r") is None
    with pytest.raises(ValueError):
        ArrivalDelays(low_quantile=1.5)


def test_a_slow_regular_sensor_holds_only_the_window_its_next_stamp_falls_in():
    """A 1.5 Hz radar beside a 10 Hz camera: once its spacing is learned, the windows before its
    next dwell close on the camera alone (0.75 of its period alone held the last ~2 of them
    until the dwell arrived); the one holding the dwell still waits for it."""
    radar_gap, cam_delay, radar_delay = 667 * MS, 20 * MS, 75 * MS
    al = TimeAligner(0.1, 0.3)
    held = {}  # window index -> ms from its end to its release
    dwell_windows = set()

    def dwell_from(ns):  # the first dwell stamped at or after T0 + ns
        return T0 + -(-ns // radar_gap) * radar_gap

    for k in range(200):
        t = T0 + k * W
        arrivals = [(t + cam_delay, "cam", t)]
        r_stamp = dwell_from(k * W)
        if r_stamp < t + W:
            arrivals.append((r_stamp + radar_delay, "radar", r_stamp))
            dwell_windows.add(k)
        for arrive, s, stamp in sorted(arrivals):
            al.add(s, stamp, s, arrival_ns=arrive)
            for w in al.release(arrive, {"cam", "radar"}):
                held[(w.start_ns - T0) // W] = (arrive - w.end_ns) / MS
    learned = {k: ms for k, ms in held.items() if k >= 30}  # 4 dwells in: the shortest spacing is known
    end = {k: T0 + (k + 1) * W for k in learned}
    quiet = [ms for k, ms in learned.items() if k not in dwell_windows
             and dwell_from((k + 1) * W) - end[k] > DELAY_MARGIN_NS]
    assert len(quiet) > 100 and max(quiet) <= cam_delay / MS  # closed by the camera's next frame
    for k in dwell_windows & set(learned):  # waited for its dwell
        assert learned[k] == pytest.approx(max(dwell_from(k * W) + radar_delay - end[k], cam_delay) / MS)
    assert sum(al.late.values()) == 0


def test_a_sensor_without_delays_of_its_own_has_its_groups_pooled_quantile_until_it_has_its_own():
    d = ArrivalDelays(quantile=1.0, min_samples=5, refresh=1, groups={"c1": "camera", "c2": "camera", "r1": "radar"})
    for i in range(5):
        d.add("c1", (30 + i) * MS)
    assert d.quantile_ns("c1") == 34 * MS
    assert d.quantile_ns("c2") == 34 * MS   # never heard: its peers' delays
    assert d.quantile_ns("r1") is None      # another group, empty
    for _ in range(4):
        d.add("c2", 80 * MS)
    assert d.quantile_ns("c2") == 80 * MS   # the pool holds c2's too
    d.add("c2", 50 * MS)
    assert d.quantile_ns("c2") == 80 * MS and d.own_quantile_ns("c2") == 80 * MS
    assert d.quantiles_ns() == {"c1": 34 * MS, "c2": 80 * MS}  # own quantiles only
    assert ArrivalDelays(min_samples=1).quantile_ns("c1") is None  # no groups: no pool


def test_a_sensor_newly_heard_is_judged_by_its_configured_period_and_its_peers_delays():
    """A shard taking over a radar (or any aligner at start-up) knows its configured period and the
    delays of the radars it already hears: a window need not wait the whole allowance for it."""
    peers = {"cam": 20 * MS, "radar": 60 * MS}
    groups = {"cam": "camera", "radar": "radar", "radar2": "radar"}

    def aligner():
        return TimeAligner(0.1, 0.3, delays=ArrivalDelays(min_samples=3, refresh=1, groups=groups),
                           nominal_period_s={"radar2": 0.5} if with_prior else None)

    for with_prior, want in ((False, []), (True, [4])):
        al = aligner()
        feed(al, peers, range(4))                 # windows 0-2 released, 3 pending
        f4 = T0 + 4 * W
        al.add("radar2", T0 + 4 * W + 10 * MS, "radar2", arrival_ns=f4 + 70 * MS)  # its first message
        for s, delay in peers.items():
            al.add(s, f4, s, arrival_ns=f4 + delay)
        al.add("cam", f4 + W, "cam", arrival_ns=f4 + W + 20 * MS)
        al.add("radar", f4 + W, "radar", arrival_ns=f4 + W + 60 * MS)
        got = al.release(f4 + W + 60 * MS, {"cam", "radar", "radar2"})
        # radar2's next message is due 0.5 s after its first: it cannot fall in window 4
        assert [k for k in starts(got) if k >= 4] == want
        assert al.released_until_ns >= T0 + 4 * W


def test_no_window_closes_early_until_every_configured_sensor_had_one_period_to_send_its_first():
    al = TimeAligner(0.1, 0.3, nominal_period_s={"cam": 0.1, "radar": 0.5})
    al.add("cam", T0, "cam", arrival_ns=T0 + 20 * MS)
    al.add("cam", T0 + W, "cam", arrival_ns=T0 + W + 20 * MS)
    assert al.release(T0 + W + 20 * MS, {"cam"}) == []        # cam is done with window 0, but warming up
    assert starts(al.release(T0 + 4 * W, {"cam"})) == [0]     # the allowance passed
    al.add("cam", T0 + 5 * W, "cam", arrival_ns=T0 + 5 * W + 20 * MS)
    # 0.52 s after the first arrival: early again (window 5 too: the next frame is due a period later)
    assert starts(al.release(T0 + 5 * W + 20 * MS, {"cam"})) == [1, 5]
