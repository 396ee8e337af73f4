"""A plot-level radar's report (``uavfuse-plots/1`` JSON) -> :class:`RadarDetections` (pure).

One report is one UDP datagram, UTF-8 JSON::

    {"format": "uavfuse-plots/1", "radar_id": "pr1", "stamp_ns": 1766260000000000000, "seq": 12,
     "plots": [{"range_m": 512.0, "az_deg": 41.5, "el_deg": 6.2,
                "radial_velocity_mps": -3.1, "snr_db": 17.0,
                "class_scores": {"quadrotor": 0.8, "bird": 0.2}}]}

``stamp_ns`` (ns since the Unix epoch) or ``t_s`` (seconds) is the measurement time;
``seq`` is optional (the bridge numbers reports itself when absent). Angles are in the
radar's configured frame (``angles = "site"``: azimuth clockwise from north and elevation
above the horizontal at the radar; ``"boresight"``: relative to the panel's boresight).
Per-plot ``range_std_m`` / ``az_std_deg`` / ``el_std_deg`` override the configured accuracy.
``class_scores`` use our class names; absent, the plot carries no class evidence (an empty
score map: fusion uses it for position only). Each plot becomes an ENU point with the
covariance of :meth:`common.radar_model.RadarGeometry.covariance_enu` (independent
range/azimuth/elevation errors, the model fusion and the simulators share).
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, ValidationError

from common.config import PlotRadarConfig
from common.config_checks import StrictBase
from common.messages import CLASSES, RadarDetection, RadarDetections
from common.radar_model import RadarGeometry

__all__ = ["MAX_REPORT_BYTES", "PlotError", "PlotReport", "parse_report", "to_message"]

MAX_REPORT_BYTES = 65_507  # one UDP datagram
_ClassName = Literal[CLASSES]  # type: ignore[valid-type]


class PlotError(ValueError):
    """A report that cannot be used; ``reason`` is the counter's key."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


class Plot(StrictBase):
    range_m: float = Field(ge=0, le=1e6)
    az_deg: float = Field(ge=-360, le=360)
    el_deg: float = Field(ge=-90, le=90)
    radial_velocity_mps: float = Field(0.0, ge=-1e4, le=1e4)
    snr_db: float = Field(0.0, ge=-100, le=300)
    range_std_m: float | None = Field(None, gt=0, le=1e4)
    az_std_deg: float | None = Field(None, gt=0, le=90)
    el_std_deg: float | None = Field(None, gt=0, le=90)
    class_scores: dict[_ClassName, Annotated[float, Field(ge=0, le=1)]] = Field(default_factory=dict)


class PlotReport(StrictBase):
    format: Literal["uavfuse-plots/1"] = "uavfuse-plots/1"
    radar_id: str = Field(min_length=1, max_length=32)
    stamp_ns: Annotated[int, Field(gt=0, lt=2**63)] | None = None
    t_s: Annotated[float, Field(gt=0, lt=9.2e9)] | None = None
    seq: Annotated[int, Field(ge=0, lt=2**63)] | None = None
    plots: Annotated[list[Plot], Field(max_length=256)]

    @property
    def time_ns(self) -> int:
        return self.stamp_ns if self.stamp_ns is not None else round(self.t_s * 1e9)


def parse_report(payload: bytes, radar: PlotRadarConfig) -> PlotReport:
    """Bytes -> a validated report for ``radar``; :class:`PlotError` with a reason otherwise."""
    if len(payload) > MAX_REPORT_BYTES:
        raise PlotError("too_large", f"{len(payload)} bytes")
    try:
        raw = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PlotError("not_json", str(e)) from None
    try:
        rep = PlotReport.model_validate(raw)
    except ValidationError as e:
        first = e.errors()[0]
        raise PlotError("invalid", f"{'.'.join(map(str, first['loc']))}: {first['msg']}") from None
    if (rep.stamp_ns is None) == (rep.t_s is None):
        raise PlotError("invalid", "give exactly one of stamp_ns or t_s")
    if rep.radar_id != radar.id:
        raise PlotError("wrong_radar", f"report for {rep.radar_id!r}, this bridge serves {radar.id!r}")
    return rep


def _site_angles(rep: PlotReport, radar: PlotRadarConfig, geo: RadarGeometry):
    """(N,) range_m, az_rad, el_rad in site angles, and (N,) bool inside the configured coverage."""
    r = np.array([p.range_m for p in rep.plots], float)
    a = np.radians([p.az_deg for p in rep.plots])
    e = np.radians([p.el_deg for p in rep.plots])
    if radar.angles == "boresight":
        az_b, el_b = a, e
        a, e = geo.boresight_to_site(az_b, el_b)
    else:
        bore = geo.enu_to_boresight(geo.rae_to_enu(np.maximum(r, 1.0), a, e))
        az_b, el_b = bore[:, 1], bore[:, 2]
    az_b = (np.asarray(az_b) + np.pi) % (2 * np.pi) - np.pi
    inside = ((r >= radar.min_range_m) & (r <= radar.max_range_m)
              & (np.abs(az_b) <= math.radians(radar.sector_az_deg) / 2 + 1e-9)
              & (np.abs(el_b) <= math.radians(radar.sector_el_deg) / 2 + 1e-9))
    return r, np.mod(np.asarray(a, float), 2 * np.pi), np.asarray(e, float), inside


def to_message(rep: PlotReport, radar: PlotRadarConfig, geo: RadarGeometry, site_name: str,
               seq: int) -> tuple[RadarDetections, int]:
    """The report as one :class:`RadarDetections` and the number of plots dropped outside coverage."""
    dets = []
    outside = 0
    if rep.plots:
        r, az, el, inside = _site_angles(rep, radar, geo)
        p_enu = geo.rae_to_enu(r, az, el).reshape(-1, 3)
        acc = radar.accuracy
        for k, p in enumerate(rep.plots):
            if not inside[k]:
                outside += 1
                continue
            sr = p.range_std_m or acc.range_std_m
            sa = math.radians(p.az_std_deg or acc.az_std_deg)
            se = math.radians(p.el_std_deg or acc.el_std_deg)
            cov = geo.covariance_enu(r[k], az[k], el[k], sr, sa, se)
            cov = 0.5 * (cov + cov.T) + np.eye(3) * 1e-9  # a numerically symmetric, positive-definite matrix
            dets.append(RadarDetection(
                range_m=float(r[k]), az_rad=float(az[k]), el_rad=float(el[k]), range_std_m=sr, az_std_rad=sa,
                el_std_rad=se, p_enu_m=[float(x) for x in p_enu[k]], cov_enu_m2=[float(v) for v in cov.reshape(9)],
                radial_velocity_mps=p.radial_velocity_mps, snr_db=p.snr_db, class_scores=dict(p.class_scores)))
    msg = RadarDetections(site=site_name, rooftop=radar.rooftop, radar_id=radar.id, stamp_ns=rep.time_ns,
                          seq=rep.seq if rep.seq is not None else seq, detections=dets)
    return msg, outside
