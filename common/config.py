"""Site configuration: one TOML file loaded by every process.

Strict pydantic models (``extra="forbid"``, no coercion). Degrees appear only here, at the edge;
every consumer gets radians and metres through the ``*_rad`` properties and :mod:`common.sensors`.

Loading (:func:`load_site`) is separate from validating (:func:`validate_site`); both raise
:class:`ConfigError`, whose ``problems`` name every offending field path with a plain reason.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from common.config_checks import ConfigError, StrictBase, site_problems
from common.config_checks import pydantic_problems as _problems
from common.console_config import ConsoleSettings
from common.notify_config import NotifyConfig
from common.plot_radar_config import PlotRadarConfig
from common.pose_config import Ident, Pose, Vec2, Vec3
from common.zones_config import AllowEntry, ZoneConfig

__all__ = [
    "ConfigError", "Wgs84", "Rooftop", "CameraConfig", "Waveform", "LinkBudget", "RadarDetectionSettings",
    "RadarConfig", "PlotRadarConfig", "ClassificationSettings", "FusionSettings", "TlsSettings", "BusSettings", "SiteConfig",
    "load_site", "validate_site"]

C_MPS = 299_792_458.0
DECISION_RULES = ("max", "min", "mean", "product", "recall", "accuracy")


_Strict = StrictBase  # extra="forbid", no NaN/inf, frozen, no text for numbers (common.config_checks)

# Vec2, Vec3, Ident and Pose live in common.pose_config (the plot-radar entry shares them)

class Wgs84(_Strict):
    lat_deg: float = Field(ge=-90, le=90, description="geodetic latitude, degrees")
    lon_deg: float = Field(ge=-180, le=180, description="longitude, degrees east")
    alt_m: float = Field(ge=-500, le=9000, description="height above the WGS84 ellipsoid, metres")


class Rooftop(_Strict):
    id: Ident
    enu_m: Vec3 | None = Field(None, description="position in the site ENU frame, metres")
    wgs84: Wgs84 | None = Field(None, description="position as WGS84 (alternative to enu_m)")

    @model_validator(mode="after")
    def _one_position(self) -> "Rooftop":
        if (self.enu_m is None) == (self.wgs84 is None):
            raise ValueError("give exactly one of enu_m or wgs84")
        return self


class CameraConfig(Pose):
    id: Ident
    rooftop: Ident
    image_size_px: Annotated[list[int], Field(min_length=2, max_length=2)] = Field(
        description="[width, height] in pixels"
    )
    hfov_deg: float | None = Field(
        None, gt=1, lt=179, description="full horizontal field of view, degrees (paper: 2 alpha)"
    )
    vfov_deg: float | None = Field(
        None, gt=1, lt=179, description="full vertical field of view, degrees (paper: 2 beta)"
    )
    K: Annotated[list[Vec3], Field(min_length=3, max_length=3)] | None = Field(
        None, description="3x3 intrinsic matrix in pixels (alternative to the FOVs)"
    )
    distortion: Annotated[list[float], Field(min_length=4, max_length=14)] | None = Field(
        None, description="OpenCV distortion coefficients k1 k2 p1 p2 [k3 [k4 k5 k6 [s1-s4 [tau_x tau_y]]]]"
    )
    fps: float = Field(10.0, gt=0, le=240, description="frame rate, frames per second")
    pixel_noise_px: float = Field(1.5, gt=0, le=50, description="1-sigma detection centre noise, pixels")
    detector_score: float | None = Field(None, gt=0, lt=1, description="score threshold (None: the card's)")
    modality: Literal["visible", "thermal"] = Field("visible", description="picks the detector model by its card")

    @field_validator("distortion")
    @classmethod
    def _opencv_distortion(cls, d: list[float] | None) -> list[float] | None:
        if d is not None and len(d) not in (4, 5, 8, 12, 14):  # common.camera_model.DISTORTION_LENGTHS
            raise ValueError(f"OpenCV's lens model takes 4, 5, 8, 12 or 14 coefficients, not {len(d)}")
        return d

    @model_validator(mode="after")
    def _intrinsics(self) -> "CameraConfig":
        w, h = self.image_size_px
        if not (16 <= w <= 8192 and 16 <= h <= 8192):
            raise ValueError("image_size_px must be within 16..8192 pixels on each side")
        has_fov = self.hfov_deg is not None and self.vfov_deg is not None
        if has_fov == (self.K is not None):
            raise ValueError("give either both hfov_deg and vfov_deg, or K")
        if self.K is not None:
            k = self.K
            if k[0][0] <= 0 or k[1][1] <= 0 or k[2] != [0.0, 0.0, 1.0] or k[1][0] != 0 or k[2][0] != 0:
                raise ValueError("K must be upper triangular with positive focal lengths and last row [0, 0, 1]")
        return self


class Waveform(_Strict):
    carrier_hz: float = Field(gt=1e8, lt=3e11, description="carrier frequency, Hz")
    bandwidth_hz: float = Field(gt=1e6, lt=1e10, description="chirp sweep bandwidth, Hz")
    chirp_duration_s: float = Field(gt=0, lt=1e-2, description="ramp duration, seconds")
    chirp_interval_s: float = Field(gt=0, lt=1e-1, description="chirp repetition interval, seconds")
    sample_rate_hz: float = Field(gt=1e3, lt=1e10, description="complex beat sample rate, Hz")
    samples_per_chirp: int = Field(ge=8, le=8192)
    chirps_per_dwell: int = Field(ge=16, le=65536)
    range_offset_m: float = Field(0.0, ge=0, description="range at zero beat frequency (stretch offset), metres")
    rx_positions_m: Annotated[list[Vec2], Field(min_length=1, max_length=64)] = Field(
        description="receive antenna phase centres in the antenna plane, [horizontal, vertical] metres"
    )

    @model_validator(mode="after")
    def _consistent(self) -> "Waveform":
        if self.chirp_interval_s < self.chirp_duration_s:
            raise ValueError("chirp_interval_s must be at least chirp_duration_s")
        if self.samples_per_chirp / self.sample_rate_hz > self.chirp_duration_s * (1 + 1e-9):
            raise ValueError("samples_per_chirp / sample_rate_hz exceeds chirp_duration_s")
        return self

    @property
    def wavelength_m(self) -> float:
        return C_MPS / self.carrier_hz

    @property
    def slope_hz_per_s(self) -> float:
        return self.bandwidth_hz / self.chirp_duration_s

    @property
    def range_bin_m(self) -> float:
        """Range spacing of one FFT bin over the sampled part of the ramp, metres."""
        sampled_bw = self.slope_hz_per_s * self.samples_per_chirp / self.sample_rate_hz
        return C_MPS / (2.0 * sampled_bw)

    @property
    def max_unambiguous_doppler_hz(self) -> float:
        """Half-width of the Doppler band the chirp rate resolves (complex sampling), Hz."""
        return 0.5 / self.chirp_interval_s

    @property
    def dwell_s(self) -> float:
        return self.chirps_per_dwell * self.chirp_interval_s


class LinkBudget(_Strict):
    tx_power_dbm: float = Field(10.0, ge=-30, le=60)
    antenna_gain_dbi: float = Field(15.0, ge=0, le=50, description="one-way gain (tx and rx each)")
    noise_figure_db: float = Field(8.0, ge=0, le=30)
    system_loss_db: float = Field(3.0, ge=0, le=40)
    beamwidth_az_deg: float = Field(60.0, gt=0, le=180, description="full -3 dB beamwidth in azimuth")
    beamwidth_el_deg: float = Field(40.0, gt=0, le=180, description="full -3 dB beamwidth in elevation")


class RadarDetectionSettings(_Strict):
    cfar_guard_cells: int = Field(2, ge=0, le=64)
    cfar_training_cells: int = Field(8, ge=1, le=256)
    cfar_pfa: float = Field(1e-5, gt=0, lt=0.1, description="false-alarm probability per range cell")
    min_snr_db: float = Field(10.0, ge=-20, le=60, description="detections below this SNR are discarded")
    microdoppler_min_snr_db: float = Field(
        14.0, ge=-20, le=60, description="below this SNR class scores are reported as uninformative"
    )
    max_targets: int = Field(8, ge=1, le=64)


class RadarConfig(Pose):
    id: Ident
    rooftop: Ident
    waveform: Waveform
    link: LinkBudget = LinkBudget()
    detection: RadarDetectionSettings = RadarDetectionSettings()
    dwell_rate_hz: float = Field(5.0, gt=0, le=100, description="dwells per second")

    @property
    def max_range_m(self) -> float:
        """The far edge of the last range bin, metres (what fusion's coverage uses)."""
        return self.waveform.range_offset_m + self.waveform.range_bin_m * self.waveform.samples_per_chirp

    @property
    def coverage_az_deg(self) -> float:
        return self.link.beamwidth_az_deg

    @property
    def coverage_el_deg(self) -> float:
        return self.link.beamwidth_el_deg


class AlertSettings(_Strict):
    min_confidence: float = Field(0.5, ge=0, le=1, description="fused score needed to raise an alert")
    update_rate_hz: float = Field(1.0, gt=0, le=50, description="periodic update alerts per track")
    track_only_labels: tuple[str, ...] = Field(
        ("airplane",), description="labels shown as tracks but never alerted (no new or periodic alert)")

    @model_validator(mode="after")
    def _known_labels(self) -> AlertSettings:
        from common.messages import CLASSES  # the wire's classes (messages does not import config)

        unknown = [c for c in self.track_only_labels if c not in CLASSES]
        if unknown:
            raise ValueError(f"track_only_labels: {unknown} not among the classes {list(CLASSES)}")
        if len(set(self.track_only_labels)) != len(self.track_only_labels):
            raise ValueError("track_only_labels: a label is listed twice")
        return self


class ClassificationSettings(_Strict):
    """The track's class belief over time (``[fusion.classification]``; see
    :class:`services.fusion.classification.ClassBelief`).

    The bayes defaults were chosen on the city demo's recorded run replayed through the
    engine (never on the paper scenarios): ``temper`` at the lowest Brier score of the
    track belief at that rate; ``change_rate_hz`` is not pinned by that run (no track there
    changes class; the Brier score is flat from 0 to 0.03 /s), so it is the smallest rate
    that still turns a settled label within seconds of sustained contrary evidence.
    """

    belief: Literal["bayes", "ema"] = Field(
        "bayes", description="bayes: recursive Bayes (HMM forward) filter; ema: moving average of the fused scores")
    change_rate_hz: float = Field(
        0.02, ge=0, le=100, description="bayes: rate at which the track's class may change, per second of capture time")
    temper: float = Field(
        0.6, gt=0, le=1, description="bayes: exponent on each window's fused scores used as a likelihood")
    score_floor: float = Field(
        0.02, gt=0, lt=1, description="bayes: fused scores below this count as this (no window rules a class out)")
    ema_tau_s: float = Field(0.4, ge=0, le=60, description="ema: smoothing time constant, seconds of capture time")


class FusionSettings(_Strict):
    rule: Literal["max", "min", "mean", "product", "recall", "accuracy"] = "max"
    time_window_s: float = Field(0.1, gt=0, le=10, description="fusion window on capture time, seconds")
    late_allowance_s: float = Field(0.3, ge=0, le=30, description="how late a message may arrive, seconds")
    max_future_s: float = Field(2.0, gt=0, le=60, description="stamps this far ahead of arrival are rejected")
    ray_gate_m: float = Field(2.0, gt=0, le=100, description="max miss distance between paired camera rays, metres")
    pixel_gate_chi2: float = Field(13.8, gt=0, le=1000, description="radar-to-camera Mahalanobis gate (chi-square, 2 dof)")
    track_gate_chi2: float = Field(16.3, gt=0, le=1000, description="track gate (chi-square, 3 dof)")
    confirm_after_s: float = Field(0.3, ge=0, le=30)
    lose_after_s: float = Field(2.0, gt=0, le=300)
    offline_after_s: float = Field(2.0, gt=0, le=60)
    stale_after_periods: float = Field(
        5.0, gt=1, le=1000, description="a sensor whose liveliness token is up but that sent nothing for this many "
        "of its configured periods (1 / fps, 1 / dwell_rate_hz; at least offline_after_s) is stale: not healthy, "
        "in alerts' degraded")
    alerts: AlertSettings = AlertSettings()
    classification: ClassificationSettings = ClassificationSettings()
    recall_table: str | None = Field(None, description="JSON file of per-sensor-kind recall U[kind][class]")
    precision_table: str | None = Field(None, description="JSON file of per-sensor-kind precision V[kind][class]")
    history_db: str = Field("uavfuse-history.sqlite", description="SQLite alert history path")
    track_history_period_s: float = Field(1.0, ge=0.0, le=3600.0, description="one published track list per "
                                          "this many seconds is kept in the history file (0: none)")
    track_history_keep_h: float = Field(6.0, gt=0.0, le=168.0, description="hours a stored track list is kept")


class TlsSettings(_Strict):
    root_ca_certificate: str
    private_key: str
    certificate: str
    enable_mtls: bool = True


class BusSettings(_Strict):
    mode: Literal["client", "peer", "router"] = "client"
    connect: list[str] = Field(["tcp/127.0.0.1:7447"], description="endpoints to connect to")
    listen: list[str] = Field([], description="endpoints to listen on (router or peer)")
    multicast_scouting: bool = False
    connect_timeout_ms: int = Field(
        10_000, ge=-1, description="how long a client waits for its router at start (-1 forever)"
    )
    lease_ms: int = Field(3000, ge=500, le=60_000, description="link lease: a frozen peer is dropped after this")
    tls: TlsSettings | None = None
    secure: bool = Field(False, description="production setting: refuse to start without TLS")

    @model_validator(mode="after")
    def _endpoints(self) -> "BusSettings":
        for ep in [*self.connect, *self.listen]:
            proto = ep.split("/", 1)[0]
            if proto not in ("tcp", "tls", "udp", "quic", "unixsock-stream"):
                raise ValueError(f"endpoint {ep!r}: unknown protocol {proto!r}")
            if proto == "tls" and self.tls is None:
                raise ValueError(f"endpoint {ep!r} needs [bus.tls] certificates")
        if self.secure and self.tls is None:
            raise ValueError("secure = true needs [bus.tls]")
        return self


class SiteInfo(_Strict):
    name: Ident
    origin: Wgs84


class SiteConfig(_Strict):
    site: SiteInfo
    rooftops: list[Rooftop] = Field(min_length=1)
    cameras: list[CameraConfig] = []
    radars: list[RadarConfig] = []
    plot_radars: list[PlotRadarConfig] = Field([], description="plot-level radars (common/plot_radar_config.py)")
    fusion: FusionSettings = FusionSettings()
    bus: BusSettings = BusSettings()
    zones: list[ZoneConfig] = Field([], max_length=64, description="protected zones (common/zones_config.py)")
    allow: list[AllowEntry] = Field([], max_length=256, description="authorised flights (common/zones_config.py)")
    notify: NotifyConfig | None = None  # [notify]: uavfuse notify's sinks (common/notify_config.py)
    console: ConsoleSettings = ConsoleSettings()  # [console]: map tiles (common/console_config.py)

    @model_validator(mode="after")
    def _references(self) -> "SiteConfig":
        roof_ids = [r.id for r in self.rooftops]
        if len(set(roof_ids)) != len(roof_ids):
            raise ValueError("rooftop ids must be unique")
        sensor_ids = [c.id for c in self.cameras] + [r.id for r in self.all_radars]
        if len(set(sensor_ids)) != len(sensor_ids):
            raise ValueError("sensor ids must be unique across cameras and radars")
        if "fusion" in roof_ids:
            raise ValueError("'fusion' is reserved and cannot be a rooftop id")
        for kind, sensors in (("cameras", self.cameras), ("radars", self.radars), ("plot_radars", self.plot_radars)):
            for s in sensors:
                if s.rooftop not in roof_ids:
                    raise ValueError(f"{kind} {s.id!r} names unknown rooftop {s.rooftop!r}")
        if not self.cameras and not self.all_radars:
            raise ValueError("a site needs at least one camera or radar")
        return self

    # -- lookups ---------------------------------------------------------------
    def camera(self, camera_id: str) -> CameraConfig:
        for c in self.cameras:
            if c.id == camera_id:
                return c
        raise KeyError(f"no camera {camera_id!r} in site {self.site.name!r}")

    def radar(self, radar_id: str) -> RadarConfig:
        for r in self.radars:
            if r.id == radar_id:
                return r
        raise KeyError(f"no radar {radar_id!r} in site {self.site.name!r}")

    def plot_radar(self, radar_id: str) -> PlotRadarConfig:
        for r in self.plot_radars:
            if r.id == radar_id:
                return r
        raise KeyError(f"no plot radar {radar_id!r} in site {self.site.name!r}")

    @property
    def all_radars(self) -> list[RadarConfig | PlotRadarConfig]:
        """FMCW and plot-level radars: what fusion fuses (both answer dwell_rate_hz, max_range_m, coverage_*)."""
        return [*self.radars, *self.plot_radars]

    def rooftop(self, rooftop_id: str) -> Rooftop:
        for r in self.rooftops:
            if r.id == rooftop_id:
                return r
        raise KeyError(f"no rooftop {rooftop_id!r}")


def validate_site(data: dict, source: str = "<site>") -> SiteConfig:
    """A parsed TOML mapping as a :class:`SiteConfig`, or :class:`ConfigError` with every problem."""
    try:
        cfg, err = SiteConfig.model_validate(data), None
    except ValidationError as e:
        cfg, err = None, e
    if problems := site_problems(data, err):  # fields and references together (common.config_checks)
        raise ConfigError(source, problems) from None
    return cfg


def load_toml(path: str | Path) -> dict:
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise ConfigError(str(p), [("(file)", f"cannot read: {err.strerror or err}")]) from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(str(p), [("(file)", f"not valid TOML: {err}")]) from None


def load_site(path: str | Path) -> SiteConfig:
    """Read and validate a site TOML file; raises :class:`ConfigError` with every problem."""
    cfg = validate_site(load_toml(path), str(path))
    return _resolve_tls_files(cfg, Path(path).resolve().parent, str(path))


def _resolve_tls_files(cfg: SiteConfig, base: Path, source: str) -> SiteConfig:
    """Make TLS paths absolute (relative to the site file) and check they exist."""
    tls = cfg.bus.tls
    if tls is None:
        return cfg
    problems, resolved = [], {}
    for name in ("root_ca_certificate", "private_key", "certificate"):
        f = Path(getattr(tls, name))
        if not f.is_absolute():
            f = base / f
        resolved[name] = str(f)
        if not f.is_file():
            why = f"file {f} does not exist (make the site's certificates first: uavfuse certs init --site FILE "
            problems.append((f"bus.tls.{name}", why + f"--out {f.parent}, deploy/README step 3)"))
    if problems:
        raise ConfigError(source, problems)
    bus = cfg.bus.model_copy(update={"tls": tls.model_copy(update=resolved)})
    return cfg.model_copy(update={"bus": bus})
