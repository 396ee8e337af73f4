"""The benchmark target check: met, not met (the worst repeat decides), not measured."""

from __future__ import annotations

import json

from tests.benchmarks._targets import TARGETS, Target, check, table


def test_the_worst_repeat_decides_and_a_missing_figure_is_not_measured(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"x": 0.9, "runs": [0.8, 1.2, 0.9], "y": None}))
    ts = (Target(1, "one figure", "a", lambda d: d["x"], ">=", 0.85),
          Target(1, "every run", "a", lambda d: d["runs"], "<=", 1.0),
          Target(1, "every run, looser", "a", lambda d: d["runs"], "<=", 1.5),
          Target(1, "no figure", "a", lambda d: d["y"], "<=", 1.0),
          Target(1, "no key", "a", lambda d: d["z"], "<=", 1.0),
          Target(1, "no file", "b", lambda d: d["x"], "<=", 1.0))
    got = [(fig, v) for _, fig, v in check(tmp_path, ts)]
    assert got[0] == ("0.9", "met")
    assert got[1] == ("1.2 (worst of 3: 0.8, 1.2, 0.9)", "not met")
    assert got[2][1] == "met"
    assert [v for _, v in got[3:]] == ["not measured"] * 3
    assert "2 of 6 met" in table(check(tmp_path, ts))


def test_every_target_reads_the_committed_results_without_error():
    from tests.benchmarks.run import HERE

    rows = check(HERE / "results")
    assert len(rows) == len(TARGETS) and all(v in ("met", "not met", "not measured") for _, _, v in rows)
    assert sum(v != "not measured" for _, _, v in rows) >= len(rows) - 2  # the committed results hold them


def test_a_glob_area_reads_every_matching_run_and_the_worst_decides(tmp_path):
    for i, v in enumerate((0.0, 1.0, 0.0), start=1):
        (tmp_path / f"run_{i}.json").write_text(json.dumps({"dups": v}))
    ts = (Target(1, "every run file", "run_*", lambda d: d["dups"], "<=", 0.0),
          Target(1, "none", "nothing_*", lambda d: d["dups"], "<=", 0.0))
    got = [(fig, v) for _, fig, v in check(tmp_path, ts)]
    assert got[0] == ("1 (worst of 3: 0, 1, 0)", "not met")
    assert got[1] == ("-", "not measured")
