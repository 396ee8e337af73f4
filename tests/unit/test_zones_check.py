"""``uavfuse zones check``: coverage per zone and altitude from the sensor models; gaps are findings; a PNG."""

from __future__ import annotations

import copy
from pathlib import Path

import cv2

from common.config import load_toml, validate_site
from services.cli import main as cli_main
from services.zones_cmd import coverage

DEMO = Path(__file__).resolve().parents[2] / "deploy" / "sites" / "demo.toml"


def test_the_stadium_has_a_3d_fix_everywhere_and_a_zone_out_of_sight_is_a_gap():
    data = copy.deepcopy(load_toml(DEMO))
    data["zones"].append({"name": "far", "polygon_enu_m": [[-900.0, -900.0], [-850.0, -900.0], [-850.0, -850.0]],
                          "ceiling_m": 100.0, "rules": [{"name": "r", "classes": ["quadrotor"], "severity": "info"}]})
    cov = {c["zone"]: c for c in coverage(validate_site(data), altitudes=[40.0, 60.0])}
    assert [lvl["alt_m"] for lvl in cov["stadium"]["levels"]] == [40.0, 60.0]
    assert all(lvl["ranged"] == 1.0 and lvl["none"] == 0.0 for lvl in cov["stadium"]["levels"])
    assert cov["stadium"]["findings"] == []
    assert all(lvl["none"] == 1.0 for lvl in cov["far"]["levels"])
    assert any(f.startswith("coverage gap: 100% of zone far at 40 m") for f in cov["far"]["findings"])


def test_the_command_writes_the_plan_and_fails_on_gaps_when_asked(tmp_path, capsys):
    out = tmp_path / "plan.png"
    assert cli_main(["zones", "check", "--site", str(DEMO), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "zone stadium" in text and "zone hospital" in text and "[FINDING] coverage gap" in text
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (800, 1000, 3)
    assert cli_main(["zones", "check", "--site", str(DEMO), "--out", str(out), "--fail-on-gaps"]) == 5
