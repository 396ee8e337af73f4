"""A plot-level radar in the site file (``[[plot_radars]]``): pose, coverage and accuracy, no waveform.

Third-party radars (Echodyne, Robin, Blighter ...) deliver plots (range, azimuth, elevation,
sometimes radial velocity and a class), not FMCW beat samples. Such a radar is described by
where it is, what it covers and how accurate its plots are; ``uavfuse plots`` (a bridge,
services/interop/plots.py) turns its reports into :class:`common.messages.RadarDetections`, so
fusion's coverage, staleness and degraded logic treat it like one of ours.
Units: metres, degrees in the file (``*_rad`` properties for consumers), Hz.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from common.config_checks import StrictBase
from common.pose_config import Ident, Pose

__all__ = ["PlotAccuracy", "PlotRadarConfig"]


class PlotAccuracy(StrictBase):
    """1-sigma errors of one plot (the radar's data sheet, or measured)."""

    range_std_m: float = Field(gt=0, le=1000, description="range error, metres")
    az_std_deg: float = Field(gt=0, le=30, description="azimuth error, degrees")
    el_std_deg: float = Field(gt=0, le=30, description="elevation error, degrees")


class PlotRadarConfig(Pose):
    id: Ident
    rooftop: Ident
    max_range_m: float = Field(gt=0, le=100_000, description="instrumented range, metres")
    min_range_m: float = Field(0.0, ge=0, description="blind range, metres")
    sector_az_deg: float = Field(gt=0, le=360, description="full azimuth coverage about the boresight; 360 = rotating")
    sector_el_deg: float = Field(gt=0, le=180, description="full elevation coverage about the boresight")
    accuracy: PlotAccuracy
    update_rate_hz: float = Field(gt=0, le=100, description="plot reports per second (a rotating radar: scans/s)")
    angles: Literal["site", "boresight"] = Field(
        "site", description="the plots' angle frame: site (azimuth from north, elevation above the horizontal at "
        "the radar) or boresight (relative to the panel's boresight, right and up positive)")

    @model_validator(mode="after")
    def _ranges(self) -> PlotRadarConfig:
        if self.min_range_m >= self.max_range_m:
            raise ValueError("min_range_m must be below max_range_m")
        return self

    # The names fusion reads for every radar (FMCW radars answer the same from their waveform and link).
    @property
    def dwell_rate_hz(self) -> float:
        """Reports per second: the period fusion's staleness and window caps are built on."""
        return self.update_rate_hz

    @property
    def coverage_az_deg(self) -> float:
        return self.sector_az_deg

    @property
    def coverage_el_deg(self) -> float:
        return self.sector_el_deg

    @property
    def az_std_rad(self) -> float:
        return math.radians(self.accuracy.az_std_deg)

    @property
    def el_std_rad(self) -> float:
        return math.radians(self.accuracy.el_std_deg)
