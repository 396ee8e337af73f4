"""``uavfuse city check --city C``: validate a city file and show its cells, districts and ownership.

Prints every problem with its field path (exit 2), else the districts, the rooftops per
district and the cell owners with all shards live and with each one gone (the take-over
plan), as text or ``--json``.
"""

from __future__ import annotations

import argparse
import json

from common import exitcodes
from services.city.ownership import MAX_OWNERS_PER_CELL, assignment, home_shards
from services.city.startup import city_or_none


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["check"], help="check: validate and show the plan")
    p.add_argument("--city", required=True, help="city TOML (deploy/sites/city-*.toml)")
    p.add_argument("--json", action="store_true")


def plan(city) -> dict:
    cells, shards, home = city.config.cells.ids(), [s.id for s in city.config.shards], home_shards(city)
    return {"city": city.name, "site": str(city.site_path), "cells": len(cells),
            "max_owners_per_cell": MAX_OWNERS_PER_CELL,
            "districts": {d.id: {"router": d.router, "cells": d.cells,
                                 "rooftops": sorted(r for r, x in city.district_of_rooftop.items() if x == d.id)}
                          for d in city.config.districts},
            "owners": assignment(cells, shards, home),
            "owners_without": {s: assignment(cells, [x for x in shards if x != s], home) for s in shards}}


def run(args: argparse.Namespace) -> int:
    city = city_or_none(args.city)
    if city is None:
        return exitcodes.BAD_CONFIG
    p = plan(city)
    if args.json:
        print(json.dumps(p, indent=2))
        return exitcodes.OK
    print(f"city {p['city']}: {p['cells']} cells, site {p['site']}, at most {MAX_OWNERS_PER_CELL} owner per cell")
    for d, v in p["districts"].items():
        print(f"  district {d} router {v['router']}: cells {' '.join(v['cells'])}; {len(v['rooftops'])} rooftops")
    by = {}
    for c, s in p["owners"].items():
        by.setdefault(s, []).append(c)
    for s, cs in sorted(by.items()):
        print(f"  {s} owns {' '.join(cs)}")
    return exitcodes.OK
