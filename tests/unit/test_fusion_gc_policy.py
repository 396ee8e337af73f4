"""GcPacer: start-up objects frozen, no automatic full collection, full ones only when idle() says."""

from __future__ import annotations

import gc

import pytest

from services.fusion.gc_policy import NO_AUTOMATIC_FULL, GcPacer


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def pacer():
    clock = Clock()
    p = GcPacer(full_every_s=10.0, clock=clock)
    p.clock = clock
    yield p
    p.restore()


def test_settle_freezes_what_is_alive_and_switches_off_automatic_full_collections(pacer):
    before = gc.get_threshold()
    assert pacer.settle() > 1000
    assert gc.get_freeze_count() > 1000  # (objects freed since leave the count)
    assert gc.get_threshold() == (before[0], before[1], NO_AUTOMATIC_FULL)
    pacer.restore()
    assert gc.get_freeze_count() == 0 and gc.get_threshold() == before


def test_idle_runs_a_full_collection_only_every_full_every_s_and_frees_cycles(pacer):
    pacer.settle()
    assert not pacer.idle()
    pacer.clock.t += 9.9
    assert not pacer.idle()

    class Node:
        pass

    for _ in range(50):  # unreachable reference cycles
        a, b = Node(), Node()
        a.other, b.other = b, a
    del a, b
    pacer.clock.t += 0.2
    assert pacer.idle()
    assert pacer.full_runs == 1 and pacer.collected >= 100 and pacer.full_ms_max >= 0.0
    assert not pacer.idle()  # the period starts again
    st = pacer.as_status()
    assert st["full_runs"] == 1 and st["frozen"] == pacer.frozen and len(st["counts"]) == 3
