"""``make bench``: run every benchmark script, then assemble BENCHMARKS.md.

Each ``tests/benchmarks/<area>.py`` is run as its own process (so one area's imports and
threads do not disturb another's timings) and must write ``results/<area>.md``; this
script prepends the machine description and concatenates the fragments in order, each
followed by ``notes/<area>.md`` where there is one (text people wrote about that area's
figures: one-off measurements, what a figure means for an issue), which a rerun keeps.
The open issues' numeric targets (``_targets.py``) are checked against the results and
tabled at the top; a run that misses one exits 2 (``--assemble-only`` only tables them).
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from tests.benchmarks._targets import check, table

ROOT = HERE.parents[1]
ORDER = ["camera_render", "detector", "detector_real", "tracker", "radar", "fusion", "fusion_latency", "zones", "bus",
         "end_to_end"]


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    flags = ""
    try:
        text = Path("/proc/cpuinfo").read_text()
        flags = ", ".join(f for f in ("avx2", "avx512f", "avx512_vnni") if f" {f}" in text)
    except OSError:
        pass
    import numpy
    import onnxruntime

    return (f"- CPU: {cpu} ({os.cpu_count()} cores; {flags})\n- Python {platform.python_version()}, numpy "
            f"{numpy.__version__}, onnxruntime {onnxruntime.__version__}\n- Assembled: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n")


def main(argv: list[str]) -> int:
    assemble_only = "--assemble-only" in argv  # rebuild BENCHMARKS.md from the last fragments
    only = set(a for a in argv if not a.startswith("--"))
    scripts = sorted(p.stem for p in HERE.glob("*.py") if p.stem != "run" and not p.stem.startswith("_"))
    scripts.sort(key=lambda s: ORDER.index(s) if s in ORDER else len(ORDER))
    failed = []
    for name in scripts:
        if assemble_only or (only and name not in only):
            continue
        print(f"== benchmark {name}", flush=True)
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        rc = subprocess.call([sys.executable, str(HERE / f"{name}.py")], cwd=ROOT, env=env)
        if rc != 0:
            failed.append(name)
    parts = ["# Benchmarks\n", "Written by `make bench` (`tests/benchmarks/run.py`). Timings are medians over repeated "
             "runs on a noisy shared machine; compare ratios measured in the same run. Each area's "
             "section comes from that area's last run (its own timestamp and load are in the section); "
             "the peer in each section was measured in the same run as uavfuse's figure.\n", "## Machine\n", machine()]
    for name in scripts:
        frag, notes = HERE / "results" / f"{name}.md", HERE / "notes" / f"{name}.md"
        if frag.exists():
            parts.append(frag.read_text().rstrip() + "\n")
        else:
            parts.append(f"## {name}\n\nNo results (the benchmark failed or was not run).\n")
        if notes.exists():  # written by people: one-off measurements and readings of the figures
            parts.append(notes.read_text().rstrip() + "\n")
    if failed:
        parts.append("\n**Failed in this run:** " + ", ".join(failed) + "\n")
    rows = check(HERE / "results")
    parts.insert(4, table(rows))
    (ROOT / "BENCHMARKS.md").write_text("\n".join(parts))
    print("wrote BENCHMARKS.md" + (f"; failed: {failed}" if failed else ""))
    missed = [f"issue {t.issue}: {t.what}: {fig} ({v}; {t.op} {t.limit:g})" for t, fig, v in rows if v != "met"]
    if missed and not assemble_only:
        print(f"TARGETS MISSED ({len(missed)} of {len(rows)}):\n  " + "\n  ".join(missed), file=sys.stderr)
    return 1 if failed else (2 if missed and not assemble_only else 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
