"""A city over real processes: core router + two district routers, two shards, the city
picture and the detection-level sensor feed, all over TCP (``uavfuse sim city``).

A target flies across the border between the two shards' cells: the city picture keeps
its global id across the border. The shard that owns it afterwards is SIGKILLed: its cells
are served again (by the other shard) within 3 s and the target keeps its id; one "new"
alert in all, and ``uavfuse alerts`` (unchanged, on the city's site file) replays the
picture's history: every alert the picture published.
"""

from __future__ import annotations

import json
import subprocess
import sys

from simulators.city_layout import city_site_toml, two_district_city_toml
from tests.conftest import ROOT


def test_border_crossing_keeps_its_id_and_a_killed_shard_is_taken_over(tmp_path):
    site = tmp_path / "site.toml"
    site.write_text(city_site_toml(cols=4, rows=1, spacing_m=300.0))   # 4 rooftops at y = 150 m
    city = tmp_path / "city.toml"
    city.write_text(two_district_city_toml(str(site), 7460, 7461, 7462))   # sim city moves them to free ports
    targets = tmp_path / "targets.json"   # 20 m/s east at y = 250 m: crosses x = 600 m at t = 4 s
    targets.write_text(json.dumps({"p0_enu_m": [[520.0, 250.0, 80.0]], "v_enu_mps": [[20.0, 0.0, 0.0]],
                                   "labels": ["quadrotor"]}))
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "services.cli", "sim", "city", "--city", str(city),
                           "--targets-file", str(targets), "--duration", "9.5", "--kill-shard-at", "7.5",
                           "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=150,
                          check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rep = json.loads((out / "city-report.json").read_text())
    cross = rep["crossings"]
    assert cross["crossings_tracked"] == 1 and cross["kept_id"] == 1, cross
    assert rep["takeover"]["victim"] == "shard-east"
    assert rep["takeover"]["cells_served_again_s"] is not None and rep["takeover"]["cells_served_again_s"] < 3.0
    assert rep["takeover_ids"]["kept_id"] == 1, rep["takeover_ids"]
    assert rep["duplicates"]["over_min"] == 0
    assert rep["alerts"]["tracks_with_new"] == 1            # one track, one "new" alert, in one history
    assert rep["alerts_cli"]["exit"] == 0                    # the operators' alerts CLI, unchanged, on the picture
    assert rep["alerts_cli"]["missing_from_history"] == 0 and rep["alerts_cli"]["alert_ids"] >= rep["alerts"]["received"] > 0
    codes = rep["exit_codes"]
    assert all(codes[n] == 0 for n in ("core-router", "router-west", "router-east", "shard-west", "picture", "feed")), (
        codes, rep.get("stop_s"))
