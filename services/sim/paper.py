"""``uavfuse sim paper``: the paper's three experiments, Tables 1-3, from this system's runs.

Each paper scenario (``deploy/scenarios/paper-*.toml``: a helicopter for the first half,
then a 4-rotor drone) runs through the whole deployment (:mod:`services.sim.deployment`).
Each target's time in view is split in two halves, the paper's "group 1" and "group 2".
For each (group, UAV) cell, from the recorded messages matched to the truth
(:func:`services.sim.scoring.match_tick`, :func:`services.sim.scoring.match_alert`):

* coordinate in the image -- median centre of the camera detections matched to the target;
* recognition accuracy by YOLOv3 -- mean score the camera gave the true class;
* coordinate by radar -- median ENU position of the matched radar detections;
* transformed coordinate -- that radar position projected into the camera (``camera.project``);
* recognition accuracy by radar -- mean score the radar gave the true class;
* proposed system -- what the system tells the operator about the target: the mean, over
  every fused window, of the true class's score in the class belief of the confirmed
  tracks matched to the target in each published track list (one sample per window, as
  the sensors' columns have one per frame or dwell; alerts, rate-limited to
  ``alerts.update_rate_hz``, only when a run recorded no track lists). The belief is the
  track's class estimate over time (``fusion.classification``: by default a recursive
  Bayes filter over the windows' fused scores), so unlike the sensors' columns it carries
  what earlier frames and dwells said. The JSON also keeps ``fused_window``: the same mean
  of the window's rule output alone (``class_scores``, no memory) -- the figure this row
  showed before the belief was on the wire, and the one used for recordings without it;
* improved accuracy -- (fused - weaker) / weaker, the paper's definition (both sensors working).

"Failed" where a sensor produced nothing matching; "(almost failed)" below 0.2 and "(chance:
failed)" at the uninformative 1/3 a sensor reports when it cannot classify. Then the
paper's published values and a check of the paper's claims on this system's numbers (the
never-worse check is made for the belief and, on a line of its own, for the window's rule
output alone).

``--thermal`` (issue 19) also runs ``paper-poor-short-thermal`` (the Table 2 case with a
thermal camera beside the visible one, ``deploy/sites/paper-thermal.toml``) into a table of
its own, "Table 2T", beside the paper's (Tables 1-3 are unchanged): the visible camera's
rows, the thermal camera's coordinate and recognition accuracy (:func:`thermal_table`), the
radar's rows and the proposed system; improved accuracy there is against the weaker of the
thermal camera and the radar. It needs a thermal detector (a model card with ``modality =
"thermal"``, or ``UAVFUSE_CAMERA_MODEL``): without one it stops before running (exit 6).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from common import exitcodes

__all__ = ["PAPER_TABLES", "add_paper_arguments", "format_table", "paper_table", "run_paper", "thermal_table"]

SCENARIOS = (("Table 1", "paper-good-short", "good light and short distance"),
             ("Table 2", "paper-poor-short", "poor light and short distance"),
             ("Table 3", "paper-good-long", "good light and long distance"))
UAVS = (("helicopter", "Helicopter"), ("quadrotor", "4-rotor drone"))

# The paper's published Tables 1-3 (rows as printed; group 1 then group 2, helicopter then drone).
PAPER_TABLES = {
    "Table 1": {"Coordinate in the image": ["(745, 559)", "(1197, 581)", "(775, 886)", "(1153, 567)"],
                "Recognition accuracy by YOLOv3": ["0.96", "0.90", "0.85", "0.84"],
                "Coordinate by radar": ["(2.5, 3.3, 2.9)", "(-3.7, 3.1, 2.1)", "(2.9, 3.4, 2.6)", "(-3.5, 3.2, 1.9)"],
                "Transformed coordinate": ["(743, 562)", "(1199, 577)", "(775, 887)", "(1150, 566)"],
                "Recognition accuracy by radar": ["0.91", "0.86", "0.93", "0.92"],
                "Recognition accuracy by the proposed system": ["0.96", "0.90", "0.93", "0.92"],
                "Improved accuracy": ["5.5%", "4.7%", "9.4%", "9.5%"]},
    "Table 2": {"Coordinate in the image": ["Failed", "(897, 521)", "(675, 685)", "Failed"],
                "Recognition accuracy by YOLOv3": ["Failed", "0.09 (almost failed)", "0.05 (almost failed)", "Failed"],
                "Coordinate by radar": ["(2.2, 3.1, 2.8)", "(-3.9, 2.9, 2.1)", "(2.5, 3.1, 2.7)", "(-3.8, 2.6, 1.8)"],
                "Transformed coordinate": ["(622, 419)", "(899, 527)", "(677, 687)", "(915, 515)"],
                "Recognition accuracy by radar": ["0.95", "0.90", "0.87", "0.82"],
                "Recognition accuracy by the proposed system": ["0.95", "0.90", "0.87", "0.82"]},
    "Table 3": {"Coordinate in the image": ["(445, 659)", "(785, 672)", "(445, 706)", "(825, 667)"],
                "Recognition accuracy by YOLOv3": ["0.86", "0.79", "0.85", "0.74"],
                "Coordinate by radar": ["(4.2, 3.9, 4.9)", "Failed", "Failed", "Failed"],
                "Transformed coordinate": ["(433, 672)", "Failed", "Failed", "Failed"],
                "Recognition accuracy by radar": ["0.11 (almost failed)", "Failed", "Failed", "Failed"],
                "Recognition accuracy by the proposed system": ["0.86", "0.79", "0.85", "0.74"]},
}
ROWS = list(PAPER_TABLES["Table 1"])
THERMAL_SCENARIO = ("Table 2T", "paper-poor-short-thermal", "poor light and short distance, with a thermal camera,")
THERMAL_ROWS = ROWS[:2] + ["Coordinate in the thermal image", "Recognition accuracy by the thermal camera"] + ROWS[2:]


CHANCE = 1.0 / 3.0  # the true-class score of an uninformative sensor (three classes)


def _failed(x: float | None) -> bool:
    """The paper's "failed" / "almost failed": nothing, or no better than chance."""
    return x is None or x < 0.2 or x <= CHANCE + 0.02


def _score_txt(x: float | None) -> str:
    if x is None:
        return "Failed"
    if x < 0.2:
        return f"{x:.2f} (almost failed)"
    return f"{x:.2f}" + (" (chance: failed)" if x <= CHANCE + 0.02 else "")


def paper_table(scenario, t0_ns: int, truth_records: list[dict], recorded: list[dict],
                camera_id: str | None = None) -> dict:
    """The four cells (group 1 heli, group 1 drone, group 2 heli, group 2 drone) of each row.

    ``camera_id`` is the camera of the camera rows (default: the site's first camera).
    Returns {"cells": [{row: text}], "values": [{numbers}]} in the paper's column order.
    """
    from common.sensors import build_cameras
    from services.sim.scoring import (
        MessageIndex,
        alert_gate_m,
        match_alert,
        match_tick,
        tick_tolerance_ns,
    )

    site = scenario.site
    cam_id, radar_id = camera_id or site.cameras[0].id, site.radars[0].id
    camera = build_cameras(site)[cam_id]
    index, tol = MessageIndex(recorded), tick_tolerance_ns(scenario)
    alerts = [r["msg"] for r in recorded if r.get("type") == "alert" and r["msg"]["event"] != "lost"]
    # each target's appearance window, split in two halves = the paper's two groups
    spans: dict[str, tuple[int, float, float]] = {}
    for tid, (cls, start_s, end_s) in scenario.appearances.items():
        spans[cls] = (tid, start_s, end_s)
    cols = [(g, cls) for g in (0, 1) for cls, _ in UAVS]

    def group_of(cls: str, t_s: float) -> int | None:
        if cls not in spans:
            return None
        _, a, b = spans[cls]
        if not a <= t_s < b:
            return None
        return 0 if t_s < (a + b) / 2 else 1

    acc = {c: {"uv": [], "cam": [], "enu": [], "rad": [], "fused": [], "fused_window": []} for c in cols}
    for tr in truth_records:
        sid = tr["sensor"]
        kind = "camera" if sid == cam_id else "radar" if sid == radar_id else None
        if kind is None:
            continue
        for tgt, det, _err in match_tick(kind, tr, index.find(sid, tr["stamp_ns"], tol[sid])):
            g = group_of(tgt["cls"], tr["t_s"])
            if g is None:
                continue
            a = acc[(g, tgt["cls"])]
            if kind == "camera":
                a["uv"].append(det["center_uv_px"])
                a["cam"].append(float(det["class_scores"].get(tgt["cls"], 0.0)))
            else:
                a["enu"].append(det["p_enu_m"])
                a["rad"].append(float(det["class_scores"].get(tgt["cls"], 0.0)))
    gate = alert_gate_m(site)
    fused_samples = [t for r in recorded if r.get("type") == "track_list"
                     for t in r["msg"]["tracks"] if t["state"] == "confirmed"] or alerts
    for al in fused_samples:
        m = match_alert(scenario, t0_ns, al, gate)
        if m is None:
            continue
        state, _, t_s = m
        g = group_of(state.cls, t_s)
        if g is not None:
            window = float(al["class_scores"].get(state.cls, 0.0))
            acc[(g, state.cls)]["fused_window"].append(window)
            acc[(g, state.cls)]["fused"].append(float(al["belief"].get(state.cls, 0.0)) if al.get("belief") else window)
    cells, values = [], []
    for c in cols:
        a = acc[c]
        uv = np.median(np.array(a["uv"]), axis=0) if a["uv"] else None
        enu = np.median(np.array(a["enu"]), axis=0) if a["enu"] else None
        proj = None
        if enu is not None:
            p, front = camera.project(enu[None, :])
            proj = p[0] if front[0] else None
        cam = float(np.mean(a["cam"])) if a["cam"] else None
        rad = float(np.mean(a["rad"])) if a["rad"] else None
        fused = float(np.mean(a["fused"])) if a["fused"] else None
        fused_window = float(np.mean(a["fused_window"])) if a["fused_window"] else None
        improved = None
        if not _failed(cam) and not _failed(rad) and fused is not None:
            improved = (fused - min(cam, rad)) / min(cam, rad)
        values.append({"uv_px": None if uv is None else uv.tolist(), "camera": cam, "radar_enu_m":
                       None if enu is None else enu.tolist(), "projected_uv_px": None if proj is None else proj.tolist(),
                       "radar": rad, "fused": fused, "fused_window": fused_window, "improved": improved,
                       "n": {k: len(v) for k, v in a.items()}})
        cells.append({
            "Coordinate in the image": "Failed" if uv is None else f"({uv[0]:.0f}, {uv[1]:.0f})",
            "Recognition accuracy by YOLOv3": _score_txt(cam),
            "Coordinate by radar": "Failed" if enu is None else "({:.1f}, {:.1f}, {:.1f})".format(*enu),
            "Transformed coordinate": "Failed" if proj is None else f"({proj[0]:.0f}, {proj[1]:.0f})",
            "Recognition accuracy by radar": _score_txt(rad),
            "Recognition accuracy by the proposed system": _score_txt(fused),
            "Improved accuracy": "-" if improved is None else f"{100 * improved:.1f}%",
        })
    return {"cells": cells, "values": values}


def thermal_table(scenario, t0_ns: int, truth_records: list[dict], recorded: list[dict]) -> dict:
    """Table 2T: :func:`paper_table` for the visible camera (the site's first), with the rows of
    the site's first ``modality = "thermal"`` camera added; improved accuracy against the
    weaker of the thermal camera and the radar. Values carry ``thermal`` (its score)."""
    thermal_id = next(c.id for c in scenario.site.cameras if c.modality == "thermal")
    vis = paper_table(scenario, t0_ns, truth_records, recorded)
    th = paper_table(scenario, t0_ns, truth_records, recorded, camera_id=thermal_id)
    cells, values = [], []
    for cv, ct, vv, vt in zip(vis["cells"], th["cells"], vis["values"], th["values"], strict=True):
        cells.append({**cv, "Coordinate in the thermal image": ct["Coordinate in the image"],
                      "Recognition accuracy by the thermal camera": ct["Recognition accuracy by YOLOv3"],
                      "Improved accuracy": ct["Improved accuracy"]})
        values.append({**vv, "thermal": vt["camera"], "thermal_uv_px": vt["uv_px"], "improved": vt["improved"],
                       "n_thermal": vt["n"]})
    return {"cells": cells, "values": values, "thermal_camera": thermal_id}


def format_table(title: str, caption: str, cells: list[dict], rows=ROWS, width: int = 22) -> list[str]:
    out = [f"{title}: identification of UAVs by the information fusion model in a {caption} scenario", ""]
    head = f"{'Group number':<44}" + f"{'1':<{2 * width}}" + f"{'2':<{2 * width}}"
    out += [head, f"{'UAV type':<44}" + "".join(f"{name:<{width}}" for _ in (0, 1) for _, name in UAVS)]
    for r in rows:
        vals = [c.get(r, "-") if isinstance(c, dict) else c for c in cells] if cells and isinstance(cells[0], dict) \
            else cells
        out.append(f"{r:<44}" + "".join(f"{v:<{width}}" for v in vals))
    return out


def claims(tables: dict[str, dict]) -> list[str]:
    """The paper's claims, checked on this system's numbers."""
    out = []

    def ok(flag: bool) -> str:
        return "holds" if flag else "does NOT hold"

    t1 = tables.get("Table 1")
    if t1:
        v = t1["values"]
        both = all(not _failed(x["camera"]) and not _failed(x["radar"]) for x in v)
        out.append(f"Table 1 (good light, short): both sensors identify every UAV -- {ok(both)}")
    t2 = tables.get("Table 2")
    if t2:
        v = t2["values"]
        cam_fail = all(_failed(x["camera"]) for x in v)
        rad_ok = all(not _failed(x["radar"]) and x["radar"] >= 0.5 for x in v)
        out.append(f"Table 2 (poor light, short): the camera fails -- {ok(cam_fail)}; the radar works -- {ok(rad_ok)}")
    t3 = tables.get("Table 3")
    if t3:
        v = t3["values"]
        rad_fail = all(_failed(x["radar"]) for x in v)
        cam_ok = all(not _failed(x["camera"]) and x["camera"] >= 0.5 for x in v)
        out.append(f"Table 3 (good light, long): the radar fails -- {ok(rad_fail)}; the camera works -- {ok(cam_ok)}")
    t2t = tables.get("Table 2T")
    if t2t:
        v = t2t["values"]
        cam_fail = all(_failed(x["camera"]) for x in v)
        th_ok = all(not _failed(x["thermal"]) and x["thermal"] >= 0.5 for x in v)
        beyond = all(x["fused"] is not None and not _failed(x["thermal"]) and not _failed(x["radar"]) for x in v)
        out.append(f"Table 2T (poor light, short, thermal camera added): the visible camera fails -- {ok(cam_fail)}; "
                   f"the thermal camera works -- {ok(th_ok)}; the proposed system no longer falls back to the "
                   f"radar alone (thermal camera and radar both inform it) -- {ok(beyond)}")
    for key, what in (("fused", "fused score (track belief)"), ("fused_window", "window's rule output alone")):
        never_worse = []
        for t in tables.values():
            for x in t["values"]:
                singles = [s for s in (x["camera"], x["radar"], x.get("thermal")) if not _failed(s)]
                if singles and x.get(key) is not None:
                    never_worse.append(x[key] >= max(singles) - 0.05)
                elif singles:
                    never_worse.append(False)
        if never_worse:
            out.append(f"{what} never worse than the better single sensor (within 0.05), "
                       f"{sum(never_worse)}/{len(never_worse)} cells -- {ok(all(never_worse))}")
    return out


def add_paper_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenarios", default=None, metavar="DIR", help="folder with paper-*.toml (default: deploy/scenarios)")
    p.add_argument("--report", default=None, metavar="DIR", help="write tables (JSON + Markdown) and run reports here")
    p.add_argument("--only", default=None, choices=[s[1] for s in (*SCENARIOS, THERMAL_SCENARIO)],
                   help="run one of the three (or the thermal one)")
    p.add_argument("--thermal", action="store_true",
                   help="also run paper-poor-short-thermal: Table 2 with a thermal camera added, as Table 2T")
    p.add_argument("--without", action="append", default=[], choices=["camera", "radar", "fusion"],
                   help="leave out this kind of agent (repeatable)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def run_paper(args: argparse.Namespace) -> int:
    from common.bus import stop_event_on_signals
    from common.config import ConfigError
    from common.logs import setup_logging
    from services.sim.run_cmd import execute, load_jsonl, summary_lines
    from simulators.scenario import load_scenario

    setup_logging(args.log_level)
    folder = Path(args.scenarios) if args.scenarios else Path(__file__).resolve().parents[2] / "deploy" / "scenarios"
    report = Path(args.report) if args.report else Path(tempfile.mkdtemp(prefix="uavfuse-paper-"))
    report.mkdir(parents=True, exist_ok=True)
    stop = stop_event_on_signals()
    tables, lines, failed = {}, [], False
    runs = [s for s in SCENARIOS if not args.only or s[1] == args.only]
    if args.thermal or args.only == THERMAL_SCENARIO[1]:
        from services.camera.agent import default_model_path

        if "camera" not in args.without and default_model_path("thermal") is None:
            print("sim paper --thermal: no thermal detector (no model card with modality 'thermal' in the model "
                  "directory, no UAVFUSE_CAMERA_MODEL): the thermal camera's agent could not start", file=sys.stderr)
            return exitcodes.MODEL_MISSING
        runs.append(THERMAL_SCENARIO)
    for title, name, caption in runs:
        try:
            scenario = load_scenario(folder / f"{name}.toml")
        except ConfigError as err:
            print(str(err), file=sys.stderr)
            return exitcodes.BAD_CONFIG
        summary, result = execute(scenario, report / name, progress=not args.no_progress, stop=stop,
                                  without=args.without)
        if result.crashed or result.interrupted:
            failed = True
            print("\n".join(summary_lines(summary)), file=sys.stderr)
            if result.interrupted:
                break
        truth = sorted((r for f in result.plan.truth_files for r in load_jsonl(f) if not r.get("header")),
                       key=lambda r: (r["stamp_ns"], r["sensor"]))
        build = paper_table if title in PAPER_TABLES else thermal_table
        tables[title] = build(scenario, result.t0_ns or 0, truth, load_jsonl(result.recorded))
        tables[title]["summary"] = summary
        if title not in PAPER_TABLES:
            lines += format_table(title, caption, tables[title]["cells"], rows=THERMAL_ROWS) + [""]
            lines += ["  the paper has no thermal camera: the same case without one is its Table 2", ""]
            continue
        lines += format_table(title, caption, tables[title]["cells"]) + [""]
        lines += ["  the paper's published values:"] + ["  " + x for x in format_table(
            title, caption, [{r: PAPER_TABLES[title].get(r, ["-"] * 4)[i] for r in ROWS} for i in range(4)])[2:]]
        lines += [""]
    lines += ["Claims of the paper, on this system's measurements:"] + ["  " + c for c in claims(tables)]
    text = "\n".join(lines)
    print(text)
    heading = "# The paper's Tables 1-3, reproduced" + (", and Table 2T (a thermal camera added)"
                                                        if THERMAL_SCENARIO[0] in tables else "")
    (report / "paper_tables.md").write_text(heading + "\n\n```\n" + text + "\n```\n")
    (report / "paper_tables.json").write_text(json.dumps({k: {"cells": v["cells"], "values": v["values"]}
                                                          for k, v in tables.items()}, indent=1))
    print(f"paper tables: {report / 'paper_tables.md'}")
    return exitcodes.FAILURE if failed else exitcodes.OK
