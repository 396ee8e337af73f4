"""Chain output -> wire messages and printable rows (pure; no I/O)."""

from __future__ import annotations

import numpy as np

from common.messages import MicroDoppler, RadarDetection, RadarDetections
from services.radar.chain import ChainResult, TargetReport
from services.radar.dwell_check import Dwell

__all__ = ["measurement_stamp_ns", "published_flash_rate_hz", "target_row", "to_detection", "to_message"]


def _opt(v, lo, hi):
    return None if v is None or not np.isfinite(v) else float(np.clip(v, lo, hi))


def measurement_stamp_ns(dwell: Dwell) -> int:
    """The time the measurements refer to: the dwell centre (start + half the dwell)."""
    return int(dwell.stamp_ns + round(0.5 * dwell.dwell_s * 1e9))


def published_flash_rate_hz(t: TargetReport) -> float | None:
    """The flash rate as published: None for a bird (its wingbeat has its own field) or when unsure."""
    return None if t.label == "bird" else t.features.published_flash_rate_hz


def to_detection(t: TargetReport) -> RadarDetection:
    f = t.features
    md = MicroDoppler(
        flash_rate_hz=_opt(published_flash_rate_hz(t), 0, 1e5),
        rotation_rate_hz=_opt(t.rotation_rate_hz, 0, 1e4),
        blade_count=t.blade_count,
        doppler_spread_hz=float(np.clip(f.tip_doppler_hz, 0, 1e6)),
        tip_speed_mps=_opt(f.tip_speed_mps, 0, 1e4),
        blade_power_ratio_db=_opt(f.blade_power_ratio_db, -200, 200),
        periodicity=float(np.clip(f.periodicity, 0, 1)),
        flash_confidence=float(np.clip(f.flash_confidence, 0, 1)),
        wingbeat_hz=_opt(f.wingbeat_hz, 0, 100) if t.label == "bird" else None,
    )
    d = t.direction
    return RadarDetection(
        range_m=float(t.detection.range_m), az_rad=float(d.az_rad), el_rad=float(np.clip(d.el_rad, -1.5708, 1.5708)),
        range_std_m=float(t.range_std_m), az_std_rad=float(d.az_std_rad), el_std_rad=float(d.el_std_rad),
        p_enu_m=[float(v) for v in np.asarray(t.p_enu_m).reshape(3)],
        cov_enu_m2=[float(v) for v in np.asarray(t.cov_enu_m2).reshape(9)],
        radial_velocity_mps=float(np.clip(f.radial_velocity_mps, -1e4, 1e4)),
        snr_db=float(np.clip(t.detection.snr_db, -100, 300)),
        class_scores={k: float(np.clip(v, 0.0, 1.0)) for k, v in t.class_scores.items()},
        micro_doppler=md,
    )


def to_message(site: str, rooftop: str, dwell: Dwell, result: ChainResult, processing_ms: float) -> RadarDetections:
    return RadarDetections(site=site, rooftop=rooftop, radar_id=dwell.radar_id, stamp_ns=measurement_stamp_ns(dwell),
                           seq=int(dwell.seq), detections=[to_detection(t) for t in result.targets],
                           processing_ms=float(min(processing_ms, 1e6)))


def target_row(t: TargetReport) -> dict:
    """One printable/JSON row per target (SI units, angles in degrees for people)."""
    f = t.features
    return {
        "range_m": round(t.detection.range_m, 3),
        "az_deg": round(float(np.degrees(t.direction.az_rad)), 3),
        "el_deg": round(float(np.degrees(t.direction.el_rad)), 3),
        "radial_velocity_mps": round(f.radial_velocity_mps, 3),
        "snr_db": round(t.detection.snr_db, 2),
        "flash_rate_hz": None if published_flash_rate_hz(t) is None else round(published_flash_rate_hz(t), 2),
        "flash_confidence": round(f.flash_confidence, 3),
        "wingbeat_hz": None if f.wingbeat_hz is None or t.label != "bird" else round(f.wingbeat_hz, 2),
        "rotation_rate_hz": None if t.rotation_rate_hz is None else round(t.rotation_rate_hz, 2),
        "blade_count": t.blade_count,
        "tip_speed_mps": None if f.tip_speed_mps is None else round(f.tip_speed_mps, 2),
        "periodicity": round(f.periodicity, 3),
        "class_scores": {k: round(v, 4) for k, v in t.class_scores.items()},
        "label": t.label,
    }
