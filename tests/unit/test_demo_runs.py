"""Interrupted, failed and concurrent demo runs (services.demo, services.sim.run_cmd)."""

import subprocess
import sys
import time

from services.demo import hold_reports_lock
from services.sim.run_cmd import summary_lines
from tests.conftest import ROOT


def test_a_failed_run_prints_no_score():
    s = {"scenario": "city-demo", "run": {"crashed": "fusion exited 1: UNIQUE constraint failed", "not_started": []},
         "fused": {"classification_accuracy": 0.93}, "evaluation": {"fused": {"fraction_correct": 0.93}}}
    lines = summary_lines(s)
    assert lines[1].startswith("RUN FAILED: fusion exited 1") and "no scores" in lines[2]
    assert not any("93" in line or "fused" in line for line in lines), lines


def test_a_second_demo_on_the_same_reports_refuses(tmp_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; sys.path.insert(0, sys.argv[1]); "
                               "from services.demo import hold_reports_lock; "
                               "lock = hold_reports_lock(__import__('pathlib').Path(sys.argv[2])); "
                               "print('held', flush=True); time.sleep(30)", str(ROOT), str(tmp_path)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert hold_reports_lock(tmp_path) is None
        assert f"pid {holder.pid}" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()
    time.sleep(0.1)
    assert hold_reports_lock(tmp_path) is not None  # released with its process
