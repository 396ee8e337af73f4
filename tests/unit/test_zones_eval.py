"""Zone events scored against the simulator's truth: a synthetic city-demo replay and hand-made failures."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.evaluation.zones_eval import score_zone_events, summarise, synthetic_run, zone_lines, zone_summary
from simulators.scenario import load_scenario
from simulators.truth import zone_visits

SCEN = Path(__file__).resolve().parents[2] / "deploy" / "scenarios"


@pytest.fixture(scope="module")
def demo_run():
    sc = load_scenario(SCEN / "city-demo.toml")
    return sc, synthetic_run(sc, seed=3)


def test_the_truth_knows_each_visit_and_the_allow_listed_helicopter(demo_run):
    sc, _ = demo_run
    v = {(x["target_id"], x["zone"]): x for x in zone_visits(sc)}
    assert v[(1, "stadium")]["enter_s"] == pytest.approx(7.02, abs=0.03)  # x = 55 m at 6 m/s from x = 10 m
    assert v[(2, "stadium")]["cls"] == "helicopter" and (5, "hospital") in v


def test_the_replay_finds_every_entry_promptly_with_no_false_zone_alert(demo_run):
    sc, out = demo_run
    s = summarise([score_zone_events(sc, out["alerts"], out["t0_ns"])])
    assert s["entries"] == 3 and s["entry_recall"] == 1.0 and s["delay_median_s"] <= 1.0
    assert s["false_alerts"] == 0 and s["allowed_entries_info"] == s["allowed_entries"] == 1


def test_missing_events_and_a_warning_for_an_allowed_flight_are_counted(demo_run):
    sc, out = demo_run
    no_enter = [a for a in out["alerts"] if a.event != "zone_enter"]
    assert summarise([score_zone_events(sc, no_enter, out["t0_ns"])])["entry_recall"] == 0.0
    heli = [a.model_copy(update={"severity": "critical"}) if a.allowed and a.event == "zone_dwell" else a
            for a in out["alerts"]]
    s = score_zone_events(sc, heli, out["t0_ns"])
    assert len(s["false_alerts"]) == sum(a.allowed is not None and a.event == "zone_dwell" for a in heli) > 0


def test_the_run_summary_shows_zone_events(demo_run):
    sc, out = demo_run
    recorded = [{"type": "alert", "msg": a.model_dump(mode="json")} for a in out["alerts"]]
    lines = zone_lines(zone_summary(sc, recorded, out["t0_ns"]))
    assert "zone_enter stadium warning" in lines[0] and "zone_dwell stadium critical" in lines[0]
    assert lines[1].startswith("zones vs truth: entries found 3/3")
