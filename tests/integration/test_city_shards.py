"""A city over real processes: core router + two district routers, two shards, the city
picture and the detection-level sensor feed, all over TCP (``uavfuse sim city``).

A target flies across the border between the two shards' cells: the city picture keeps
its global id across the border. The shard that owns it afterwards is SIGKILLed: its cells
are served again (by the other shard) within 3 s and the target keeps its id.
"""

from __future__ import annotations

import json
import subprocess
import sys

from simulators.city_layout import city_site_toml
from tests.conftest import ROOT

CITY = """
[city]
name = "city"
site = "{site}"
core_router = "tcp/127.0.0.1:7460"
margin_m = 100.0

[cells]
origin_enu_m = [0.0, 0.0]
size_m = 600.0
cols = 2
rows = 1

[[districts]]
id = "west"
router = "tcp/127.0.0.1:7461"
cells = ["c0-0"]

[[districts]]
id = "east"
router = "tcp/127.0.0.1:7462"
cells = ["c1-0"]

[[shards]]
id = "shard-west"
district = "west"

[[shards]]
id = "shard-east"
district = "east"
"""


def test_border_crossing_keeps_its_id_and_a_killed_shard_is_taken_over(tmp_path):
    site = tmp_path / "site.toml"
    site.write_text(city_site_toml(cols=4, rows=1, spacing_m=300.0))   # 4 rooftops at y = 150 m
    city = tmp_path / "city.toml"
    city.write_text(CITY.format(site=site))
    targets = tmp_path / "targets.json"   # 20 m/s east at y = 250 m: crosses x = 600 m at t = 4 s
    targets.write_text(json.dumps({"p0_enu_m": [[520.0, 250.0, 80.0]], "v_enu_mps": [[20.0, 0.0, 0.0]],
                                   "labels": ["quadrotor"]}))
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "services.cli", "sim", "city", "--city", str(city),
                           "--targets-file", str(targets), "--duration", "9.5", "--kill-shard-at", "7.5",
                           "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=150)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rep = json.loads((out / "city-report.json").read_text())
    cross = rep["crossings"]
    assert cross["crossings_tracked"] == 1 and cross["kept_id"] == 1, cross
    assert rep["takeover"]["victim"] == "shard-east"
    assert rep["takeover"]["cells_served_again_s"] is not None and rep["takeover"]["cells_served_again_s"] < 3.0
    assert rep["takeover_ids"]["kept_id"] == 1, rep["takeover_ids"]
    assert rep["duplicates"]["over_min"] == 0
    assert rep["alerts"]["tracks_with_new"] == 1            # one track, one "new" alert, in one history
    codes = rep["exit_codes"]
    assert all(codes[n] == 0 for n in ("core-router", "router-west", "router-east", "shard-west", "picture", "feed"))
