"""The open issues' numeric targets, checked against the benchmarks' last results.

Each :class:`Target` reads one ``results/<area>.json`` and gives one figure, or one per
repeat where the issue asks for every repeat (the worst repeat then decides). ``make bench``
prints the table into BENCHMARKS.md and fails when any target is missed or its figure is
absent, so a figure that slips is a red run, not the best repeat quoted.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = ["TARGETS", "Target", "check", "table"]

GRID = "held-out grid (seed 2; site and random radars)"  # radar_robustness.json's section for issue 15
CITY_RUN = "city_sim_*"  # every real-process `uavfuse sim city` report (issue 20): the worst run decides


@dataclass(frozen=True)
class Target:
    issue: int
    what: str
    area: str                              # results/<area>.json (a '*' in it: every matching file, one figure each)
    get: Callable[[dict], float | list]    # the figure, or one per repeat
    op: str                                # "<=" or ">="
    limit: float

    def verdict(self, results_dir: Path) -> tuple[str, str]:
        """(figure as text, "met" | "not met" | "not measured")."""
        try:
            if "*" in self.area:
                paths = sorted(results_dir.glob(f"{self.area}.json"))
                value = [self.get(json.loads(p.read_text())) for p in paths]
            else:
                value = self.get(json.loads((results_dir / f"{self.area}.json").read_text()))
        except (OSError, ValueError, KeyError, IndexError, TypeError, ZeroDivisionError):
            return "-", "not measured"
        values = [float(v) for v in (value if isinstance(value, list) else [value]) if v is not None]
        if not values:
            return "-", "not measured"
        worst = max(values) if self.op == "<=" else min(values)
        ok = worst <= self.limit if self.op == "<=" else worst >= self.limit
        shown = f"{worst:.4g}" if len(values) == 1 else f"{worst:.4g} (worst of {len(values)}: " + ", ".join(
            f"{v:.4g}" for v in values) + ")"
        return shown, "met" if ok else "not met"


def _real(d: dict, model: str = "int8") -> dict:
    return d["accuracy"][model] if "accuracy" in d else d["real_val"][model]


def _int8_gap(d: dict) -> list[float]:
    """fp32 - int8 on the real validation videos: AP50 >= 16 px, 8-16 px, class accuracy."""
    f, i = _real(d, "fp32"), _real(d, "int8")
    return [f["agnostic_ap50"]["ge16"] - i["agnostic_ap50"]["ge16"], f["agnostic_ap50"]["8to16"] - i["agnostic_ap50"]["8to16"],
            f["at_threshold"]["class_accuracy_matched"] - i["at_threshold"]["class_accuracy_matched"]]


def _ingest(d: dict) -> list[float]:
    i = d["ingest"]
    return [f / r for f, r in zip(i["fusion_capacity_per_s"], i["raw_capacity_per_s"])]


def _footage(issue: int, name: str, area: str) -> tuple[Target, ...]:
    """The targets the visible (13) and thermal (19) issues share, on their validation videos, int8."""
    return (
        Target(issue, f"{name}, int8: class-agnostic AP50, labels >= 16 px", area,
               lambda d: _real(d)["agnostic_ap50"]["ge16"], ">=", 0.85),
        Target(issue, f"{name}, int8: AP50, 8-16 px labels", area, lambda d: _real(d)["agnostic_ap50"]["8to16"], ">=", 0.6),
        Target(issue, f"{name}, int8: per-class AP50 >= 16 px (each class)", area,
               lambda d: list(_real(d)["per_class_ap50_ge16"].values()), ">=", 0.75),
        Target(issue, f"{name}, int8: airplane frames called a UAV class", area,
               lambda d: _real(d)["at_threshold"]["airplane_frames_called_uav"], "<=", 0.05))


TARGETS: tuple[Target, ...] = (
    *_footage(13, "real video", "detector_real"),
    Target(13, "real video, int8: the same, centre-hit match", "detector_real",
           lambda d: _real(d)["agnostic_ap50_centre"]["ge16"], ">=", 0.92),
    Target(13, "real video, int8: classification accuracy of matched detections", "detector_real",
           lambda d: _real(d)["at_threshold"]["class_accuracy_matched"], ">=", 0.90),
    Target(13, "real video, int8: false boxes per frame (IoU 0.5)", "detector_real",
           lambda d: _real(d)["at_threshold"]["false_boxes_per_frame_iou50"], "<=", 0.05),
    Target(13, "real video: int8 within 1 point of fp32 (AP50 >= 16, 8-16 px, class accuracy)", "detector_real",
           _int8_gap, "<=", 0.01),
    Target(13, "real video, the agent's DeepSORT: IDF1 overall", "detector_real",
           lambda d: d["tracking_int8"]["idf1_overall"], ">=", 0.85),
    Target(13, "int8 inference at 640x512, median ms (2 threads)", "detector_real",
           lambda d: d["speed"]["int8"]["infer_ms_median"], "<=", 15.0),
    Target(13, "rendered held-out, int8: AP50 day >= 16 px", "detector",
           lambda d: d["results"]["int8"]["ap50_day_ge16px"], ">=", 0.94),
    Target(15, "radar held-out grid: class accuracy at SNR >= 10 dB", "radar_robustness",
           lambda d: d[GRID]["accuracy_snr_ge_10"][0], ">=", 0.98),
    Target(15, "radar held-out grid: accuracy >= 10 dB per class and per motion state (each)", "radar_robustness",
           lambda d: [v[0] for k in ("per_class_snr_ge_10", "per_motion_snr_ge_10") for v in d[GRID][k].values()],
           ">=", 0.97),
    Target(15, "radar held-out grid: class accuracy at 5-10 dB", "radar_robustness",
           lambda d: d[GRID]["accuracy_5_10"][0], ">=", 0.90),
    Target(15, "radar held-out grid: ECE per SNR band (each)", "radar_robustness",
           lambda d: [v[0] for v in d[GRID]["ece_per_band"].values()], "<=", 0.05),
    Target(15, "radar held-out grid: rotorcraft flash rate within 3 % at >= 15 dB", "radar_robustness",
           lambda d: d[GRID]["flash"]["within_3pct"], ">=", 0.98),
    Target(15, "radar held-out grid: flash-rate octave errors", "radar_robustness",
           lambda d: d[GRID]["flash"]["octave_errors"], "<=", 0.005),
    Target(15, "radar benchmark's dwells: class accuracy at SNR >= 10 dB", "radar",
           lambda d: d["accuracy"]["class_accuracy_snr_ge_10"], ">=", 0.98),
    Target(15, "radar benchmark's dwells: flash rate within 3 % at SNR >= 15 dB", "radar",
           lambda d: d["accuracy"]["flash_rate_within_3pct_snr_ge_15"], ">=", 0.98),
    Target(15, "radar: a dwell, median CPU ms", "radar",
           lambda d: d["performance"]["chain_median_cpu_ms"], "<=", 10.0),
    Target(16, "zone part of a fusion step at 20 x 10 x 10 zones, CPU p99 ms (every run)", "zones",
           lambda d: d["with_zones"]["zone_part_cpu"]["p99_ms_runs"], "<=", 1.0),
    Target(16, "zones added to the fusion step's CPU p99, paired on the same steps, ms (every run)", "zones",
           lambda d: d["added_cpu_p99_paired_ms"]["runs"], "<=", 1.0),
    *_footage(19, "thermal", "detector_thermal"),
    Target(19, "thermal int8 inference at 320x256, median ms (1 thread)", "detector_thermal",
           lambda d: d["speed"]["1 thread"]["320x256 real"]["int8"]["infer_ms_median"], "<=", 8.0),
    Target(20, "city (2 shards): border crossings keeping their global id (%)", CITY_RUN,
           lambda d: d["crossings"]["continuity_pct"], ">=", 99.0),
    Target(20, "city: duplicated confirmed tracks lasting more than 1 s", CITY_RUN,
           lambda d: d["duplicates"]["over_min"], "<=", 0),
    Target(20, "city: a killed shard's cells served again, s", CITY_RUN,
           lambda d: d["takeover"]["cells_served_again_s"], "<=", 3.0),
    Target(20, "city: capture -> city alert p99 ms", CITY_RUN,
           lambda d: d["alert_latency"]["p99_ms"], "<=", 200.0),
    Target(21, "fusion step at 20 x 10, CPU p99 ms (the worst repeat)", "fusion",
           lambda d: d["headline"]["check"]["cpu_p99_ms_range"][1], "<=", 15.0),
    Target(21, "fusion step at 20 x 10, CPU p99.9 ms (the worst repeat)", "fusion",
           lambda d: d["headline"]["check"]["cpu_p999_ms_range"][1], "<=", 20.0),
    Target(21, "fusion ingest / raw zenoh-python (every repeat)", "end_to_end", _ingest, ">=", 0.60),
    Target(21, "capture -> alert p99 ms, demo site", "fusion_latency",
           lambda d: d["verdict"]["normal_p99_ms"], "<=", 100.0),
    Target(21, "capture -> alert p99 ms while a sensor falls silent", "fusion_latency",
           lambda d: d["verdict"]["silent_p99_ms"], "<=", 150.0),
    Target(21, "int8 detector, share of the fp32-equivalent peak (%)", "detector_real",
           lambda d: d["speed"]["int8"]["pct_fp32_peak"], ">=", 70.0),
)


def check(results_dir: Path, targets: tuple[Target, ...] = TARGETS) -> list[tuple[Target, str, str]]:
    """(target, figure, verdict) for each target."""
    return [(t, *t.verdict(results_dir)) for t in targets]


def table(rows: list[tuple[Target, str, str]]) -> str:
    """The checked targets as a Markdown section."""
    met = sum(v == "met" for _, _, v in rows)
    out = ["## Targets of the open issues", "",
           (f"{met} of {len(rows)} met, from each area's last results (`tests/benchmarks/_targets.py`; where "
            "an issue asks for every repeat, the worst repeat decides). `make bench` fails while any is "
            "missed or not measured."), "",
           "| issue | target | figure | limit | |", "|---|---|---|---|---|"]
    out += [f"| {t.issue} | {t.what} | {fig} | {t.op} {t.limit:g} | {v} |" for t, fig, v in rows]
    return "\n".join(out) + "\n"
