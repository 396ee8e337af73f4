"""`uavfuse sim run --console` and `make demo` add the operator console to the run (plan only)."""

from __future__ import annotations

import socket

from services.demo import console_listen
from services.sim.deployment import plan_run
from simulators.scenario import load_scenario
from tests.conftest import ROOT


def test_the_console_is_planned_only_when_asked_for(tmp_path):
    sc = load_scenario(ROOT / "deploy" / "scenarios" / "city-demo.toml")
    assert "console" not in plan_run(sc, tmp_path, 7999).agents
    plan = plan_run(sc, tmp_path, 7999, console_listen="127.0.0.1:8123")
    argv = plan.agents["console"]
    assert argv[argv.index("--listen") + 1] == "127.0.0.1:8123" and "--loopback-role" in argv
    assert plan.console_url == "http://localhost:8123/"
    assert "console" not in plan.tokens.values()  # the run does not wait for it


def test_the_demo_console_moves_off_a_taken_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        taken = s.getsockname()[1]
        where = console_listen(taken)
    assert where.startswith("127.0.0.1:") and where != f"127.0.0.1:{taken}"
