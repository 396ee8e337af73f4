"""Cells and rendezvous ownership: deterministic, minimal movement, district locality."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.city_config import load_city
from services.city.cells import CellMap
from services.city.ownership import assignment, home_shards, owned_cells, rank

CITY = Path(__file__).resolve().parents[2] / "deploy" / "sites" / "city-small.toml"


def test_rendezvous_moves_only_the_gone_shards_cells():
    cells = [f"c{i}-0" for i in range(60)]
    shards = ["a", "b", "c", "d"]
    full = assignment(cells, shards)
    assert set(full.values()) == set(shards)             # 60 cells over 4 shards: all get some
    less = assignment(cells, ["a", "b", "d"])
    moved = [c for c in cells if full[c] != less[c]]
    assert moved and all(full[c] == "c" for c in moved)  # only c's cells move
    assert all(less[c] == rank(c, ["a", "b", "d"])[0] for c in moved)
    assert assignment(cells, []) == dict.fromkeys(cells)


def test_every_shard_computes_the_same_owners():
    cells = [f"c{i}-1" for i in range(20)]
    live = {"x", "y", "z"}
    mine = [owned_cells(s, cells, live) for s in sorted(live)]
    assert set().union(*mine) == set(cells)
    assert sum(len(m) for m in mine) == len(cells)       # at most one owner per cell


def test_home_district_first_then_anyone():
    city = load_city(CITY)
    home = home_shards(city)
    both = assignment(city.config.cells.ids(), ["shard-west", "shard-east"], home)
    assert {c for c, s in both.items() if s == "shard-west"} == set(city.config.districts[0].cells)
    alone = assignment(city.config.cells.ids(), ["shard-east"], home)
    assert set(alone.values()) == {"shard-east"}


def test_cell_lookup_and_distance_outside():
    city = load_city(CITY)
    cm = CellMap(city.config.cells)
    assert cm.cell_of([10.0, 10.0, 50.0]) == "c0-0"
    assert cm.cell_of([1499.0, 1124.0]) == "c3-2"
    assert cm.cell_of([-1.0, 10.0]) is None and cm.cell_of([1500.0, 10.0]) is None
    d = cm.distance_outside_m({"c0-0"}, np.array([[100.0, 100.0], [475.0, 100.0], [475.0, 475.0]]))
    assert np.allclose(d, [0.0, 100.0, np.hypot(100.0, 100.0)])
