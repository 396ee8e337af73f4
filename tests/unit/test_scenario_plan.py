"""What `uavfuse sim run` starts, decided before anything starts (plan_run)."""

from __future__ import annotations

from pathlib import Path

from common import keys
from services.sim.deployment import plan_run
from simulators.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_plan_for_the_demo_site(tmp_path):
    sc = load_scenario(ROOT / "deploy" / "scenarios" / "city-demo.toml")
    plan = plan_run(sc, tmp_path, 7999)
    assert plan.endpoint == "tcp/127.0.0.1:7999"
    assert set(plan.rooftops) == {"north", "west", "east"}
    sensors = [c.id for c in sc.site.cameras] + [r.id for r in sc.site.radars]
    assert sorted(plan.playbacks) == sorted(f"play-{s}" for s in sensors)  # one playback per sensor
    for argv in plan.playbacks.values():
        assert "--t0-from-stdin" in argv and argv[argv.index("--connect") + 1] == plan.endpoint
    expected = {keys.presence("demo", c.rooftop, "camera", c.id) for c in sc.site.cameras}
    expected |= {keys.presence("demo", r.rooftop, "radar", r.id) for r in sc.site.radars}
    expected.add(keys.fusion("demo", "service"))
    assert set(plan.tokens) == expected and not plan.missing
    for argv in plan.agents.values():
        assert str(sc.site_path) in argv


def test_rooftops_and_without(tmp_path):
    sc = load_scenario(ROOT / "deploy" / "scenarios" / "city-demo.toml")
    first = [r.id for r in sc.site.rooftops][0]
    plan = plan_run(sc, tmp_path, 7999, rooftops=1, without=frozenset({"camera"}))
    assert plan.rooftops == [first]
    assert all(k.split("/")[2] in (first, "fusion") for k in plan.tokens)
    assert not any(n.startswith("camera-") for n in plan.agents)
    assert any("left out" in m for m in plan.missing)
    assert all(sc.site.rooftop(first) for _ in plan.playbacks)
    ids = {argv[argv.index("--sensors") + 1] for argv in plan.playbacks.values()}
    on_roof = {c.id for c in sc.site.cameras if c.rooftop == first} | {r.id for r in sc.site.radars if r.rooftop == first}
    assert ids == on_roof
