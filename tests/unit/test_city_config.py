"""City file: validation with field paths, districts of rooftops, the shipped city."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from common.city_config import ConfigError, load_city, validate_city

SITES = Path(__file__).resolve().parents[2] / "deploy" / "sites"


def _data() -> dict:
    return tomllib.loads((SITES / "city-small.toml").read_text())


def test_shipped_city_loads_with_every_rooftop_in_a_district():
    city = load_city(SITES / "city-small.toml")
    assert city.name == city.site.site.name == "city"
    assert len(city.site.rooftops) == 20 and len(city.district_of_rooftop) == 20
    assert city.district_of_rooftop["r0-0"] == "west" and city.district_of_rooftop["r4-3"] == "east"
    assert city.ordinal == {"shard-west": 1, "shard-east": 2}


def test_every_problem_named_by_field_path():
    d = _data()
    d["districts"][1]["cells"].append("c0-0")       # already west's
    d["districts"][1]["cells"].append("c9-9")       # not in the grid
    d["districts"][0]["router"] = "carrier-pigeon"
    d["shards"][1]["district"] = "north"
    d["shards"].append({"id": "shard-west", "district": "west"})
    with pytest.raises(ConfigError) as e:
        validate_city(d, "city.toml", SITES)
    paths = dict(e.value.problems)
    assert "already in district 'west'" in paths["districts.1.cells.6"]
    assert "unknown cell 'c9-9'" in paths["districts.1.cells.7"]
    assert "endpoint" in paths["districts.0.router"]
    assert "unknown district 'north'" in paths["shards.1.district"]
    assert "duplicate shard id" in paths["shards.2.id"]


def test_field_errors_and_unknown_fields_are_typed():
    d = _data()
    d["cells"]["size_m"] = -5
    d["city"]["colour"] = "red"
    with pytest.raises(ConfigError) as e:
        validate_city(d, "city.toml", SITES)
    paths = [p for p, _ in e.value.problems]
    assert "cells.size_m" in paths and "city.colour" in paths


def test_cells_in_no_district_and_rooftops_outside_the_grid():
    d = _data()
    d["districts"][1]["cells"].remove("c2-2")
    d["cells"]["cols"] = 3  # 1125 m wide: the easternmost rooftops (x = 1350 m) fall outside
    with pytest.raises(ConfigError) as e:
        validate_city(d, "city.toml", SITES)
    text = str(e.value)
    assert "lies outside the cell grid" in text
    assert "c2-2" in dict(e.value.problems)["districts"]


def test_site_problems_are_reported_under_city_site(tmp_path):
    d = _data()
    d["city"]["site"] = str(tmp_path / "missing.toml")
    with pytest.raises(ConfigError) as e:
        validate_city(d, "city.toml", SITES)
    assert e.value.problems[0][0] == "city.site" and "cannot read" in e.value.problems[0][1]
