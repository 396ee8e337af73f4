"""Wire messages: pydantic models, one per payload kind (see ``common/README.md``).

Every model is strict: unknown fields, wrong types, NaN/inf and out-of-range values are
rejected. Encoding and decoding live in :mod:`common.codec`; nothing else parses payloads.
"""

from __future__ import annotations

import typing
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = [
    "SCHEMA_VERSION", "READABLE_SCHEMA_VERSIONS", "CLASSES", "V1_CLASSES", "ClassScores",
    "CameraDetection", "CameraDetections", "MicroDoppler", "RadarDetection", "RadarDetections",
    "CameraFrame", "CameraCrop", "CameraSnapshot", "RadarDwell", "FusedTrack", "TrackList", "Alert", "AlertAck", "SEVERITIES", "ALERT_EVENTS",
    "ZONE_EVENTS",
]

SCHEMA_VERSION = 3  # what this build writes (common/README.md, "Schema versions")
READABLE_SCHEMA_VERSIONS = (1, 2, 3)  # what it reads: every valid v1 / v2 message is a valid v3 message
CLASSES: tuple[str, ...] = ("helicopter", "quadrotor", "bird", "airplane")  # order is part of the contract
V1_CLASSES: tuple[str, ...] = CLASSES[:3]  # schema version 1's classes

Prob = Annotated[float, Field(ge=0.0, le=1.0)]
StampNs = Annotated[int, Field(ge=0, lt=2**63)]
Ident = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
PosEnu = Annotated[list[Annotated[float, Field(ge=-1e6, le=1e6)]], Field(min_length=3, max_length=3)]  # |x| <= 1e6 m
Mat3 = Annotated[list[float], Field(min_length=9, max_length=9)]  # row-major 3x3
# class -> score; a class absent from the map is one the sender does not score (no evidence
# for or against it; in a v1 message an absent v1 class scores 0: common/README.md)
ClassScores = dict[Literal["helicopter", "quadrotor", "bird", "airplane"], Prob]
Label = Literal["helicopter", "quadrotor", "bird", "airplane", "unknown"]
Version = Literal[1, 2, 3]
Severity = Literal["info", "warning", "critical"]
SEVERITIES: tuple[str, ...] = ("info", "warning", "critical")  # in rising order
ZONE_EVENTS: tuple[str, ...] = ("zone_enter", "zone_dwell", "zone_exit", "zone_approach")
ALERT_EVENTS: tuple[str, ...] = ("new", "update", "lost", *ZONE_EVENTS, "ack", "escalate")
AlertEvent = Literal["new", "update", "lost", "zone_enter", "zone_dwell", "zone_exit", "zone_approach", "ack",
                     "escalate"]
OperatorName = Annotated[str, Field(pattern=r"^[^\x00-\x1f\x7f]{1,64}$")]  # printable, 1-64 characters
Note = Annotated[str, Field(pattern=r"^[^\x00-\x09\x0b-\x1f\x7f]{0,500}$")]  # printable or newline, <= 500
if (typing.get_args(typing.get_args(ClassScores)[0]) != CLASSES or typing.get_args(Version) != READABLE_SCHEMA_VERSIONS
        or typing.get_args(AlertEvent) != ALERT_EVENTS or typing.get_args(Severity) != SEVERITIES):
    raise RuntimeError("common.messages: the class / version literals and CLASSES / READABLE_SCHEMA_VERSIONS differ")

_BIG_M = 1e6  # no coordinate in a city site is a thousand kilometres away


class _Msg(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


def _finite_coords(v: list[float]) -> list[float]:
    if max(v) > _BIG_M or min(v) < -_BIG_M:
        raise ValueError("coordinate out of range (|x| > 1e6 m)")
    return v


def _check_cov(v: list[float]) -> list[float]:
    if v[0] < 0 or v[4] < 0 or v[8] < 0:  # the diagonal of the row-major 3x3
        raise ValueError("covariance diagonal must be non-negative")
    return v


class CameraDetection(_Msg):
    """One detection; its box order (x2 >= x1, y2 >= y1), its place in the image and its single
    appearance form are checked by the enclosing :class:`CameraDetections`."""

    bbox_px: Annotated[list[float], Field(min_length=4, max_length=4)] = Field(
        description="x1, y1, x2, y2 in pixels of the source image")
    center_uv_px: Vec2
    class_scores: ClassScores
    score: Prob = Field(description="detection (objectness x class) score")
    track_id: Annotated[int, Field(ge=0, lt=2**53)] | None = None
    appearance: Annotated[list[float], Field(max_length=512)] | None = Field(
        None, description="appearance vector as floats (any producer); the agent sends appearance_i8")
    appearance_i8: Annotated[bytes, Field(max_length=512)] | None = Field(
        None, description="appearance vector quantised to int8: component = byte (two's complement) / 127")



def _image_size(size_px) -> tuple[int, int]:
    """A camera message's ``image_size_px`` checked (validators also run on the fast views: a function)."""
    w, h = size_px
    if not (0 < w <= 16384 and 0 < h <= 16384):
        raise ValueError("image_size_px out of range")
    return w, h


class _CameraMsg(_Msg):
    """What every camera agent message starts with: who sent it, which frame, its size."""

    schema_version: Version = SCHEMA_VERSION
    kind: str  # each message's own literal
    site: Ident
    rooftop: Ident
    camera_id: Ident
    stamp_ns: StampNs = Field(description="capture time, ns since the Unix epoch")
    seq: Annotated[int, Field(ge=0, lt=2**63)]
    image_size_px: Annotated[list[int], Field(min_length=2, max_length=2)]


class CameraDetections(_CameraMsg):
    kind: Literal["camera_detections"] = "camera_detections"
    detections: Annotated[list[CameraDetection], Field(max_length=256)]
    processing_ms: Annotated[float, Field(ge=0, le=1e6)] = 0.0

    @model_validator(mode="after")
    def _inside(self) -> "CameraDetections":
        w, h = _image_size(self.image_size_px)
        # the detections' own rules are checked here too (one pass over them, the decoder's hot path)
        for i, d in enumerate(self.detections):
            u, v = d.center_uv_px
            if not (0 <= u <= w and 0 <= v <= h):
                raise ValueError(f"detections.{i}.center_uv_px lies outside the {w}x{h} image")
            x1, y1, x2, y2 = d.bbox_px
            if not (x2 >= x1 and y2 >= y1):
                raise ValueError(f"detections.{i}.bbox_px must have x2 >= x1 and y2 >= y1")
            if x1 < -1 or y1 < -1 or x2 > w + 1 or y2 > h + 1:
                raise ValueError(f"detections.{i}.bbox_px lies outside the {w}x{h} image")
            if d.appearance is not None and d.appearance_i8 is not None:
                raise ValueError(f"detections.{i}: give appearance or appearance_i8, not both")
        return self


class MicroDoppler(_Msg):
    flash_rate_hz: Annotated[float, Field(ge=0, le=1e5)] | None = None
    rotation_rate_hz: Annotated[float, Field(ge=0, le=1e4)] | None = None
    blade_count: Annotated[int, Field(ge=1, le=16)] | None = None
    doppler_spread_hz: Annotated[float, Field(ge=0, le=1e6)] = 0.0
    tip_speed_mps: Annotated[float, Field(ge=0, le=1e4)] | None = None
    blade_power_ratio_db: Annotated[float, Field(ge=-200, le=200)] | None = None
    periodicity: Prob = 0.0
    flash_confidence: Prob | None = None  # optional: confidence of flash_rate_hz (null rate when low)
    wingbeat_hz: Annotated[float, Field(ge=0, le=100)] | None = None  # optional: a bird's wingbeat


class RadarDetection(_Msg):
    range_m: Annotated[float, Field(ge=0, le=_BIG_M)]
    az_rad: Annotated[float, Field(ge=-7, le=7)] = Field(description="site azimuth, clockwise from north")
    el_rad: Annotated[float, Field(ge=-1.5708, le=1.5708)]
    range_std_m: Annotated[float, Field(gt=0, le=1e4)]
    az_std_rad: Annotated[float, Field(gt=0, le=7)]
    el_std_rad: Annotated[float, Field(gt=0, le=7)]
    p_enu_m: PosEnu
    cov_enu_m2: Mat3
    radial_velocity_mps: Annotated[float, Field(ge=-1e4, le=1e4)]
    snr_db: Annotated[float, Field(ge=-100, le=300)]
    class_scores: ClassScores
    micro_doppler: MicroDoppler = MicroDoppler()

    @field_validator("cov_enu_m2")
    @classmethod
    def _cov(cls, v):
        return _check_cov(v)


class RadarDetections(_Msg):
    schema_version: Version = SCHEMA_VERSION
    kind: Literal["radar_detections"] = "radar_detections"
    site: Ident
    rooftop: Ident
    radar_id: Ident
    stamp_ns: StampNs = Field(description="capture time of the dwell centre (start + half a dwell), ns since the Unix epoch")
    seq: Annotated[int, Field(ge=0, lt=2**63)]
    detections: Annotated[list[RadarDetection], Field(max_length=256)]
    processing_ms: Annotated[float, Field(ge=0, le=1e6)] = 0.0


class CameraFrame(_Msg):
    """A raw frame from a camera (or the camera simulator), JPEG-encoded."""

    schema_version: Version = SCHEMA_VERSION
    kind: Literal["camera_frame"] = "camera_frame"
    camera_id: Ident
    stamp_ns: StampNs
    seq: Annotated[int, Field(ge=0, lt=2**63)]
    jpeg: bytes = Field(max_length=16 * 2**20)


class CameraCrop(_Msg):
    """One detection's JPEG crop; boxes are edge coordinates (as ``bbox_px``) in full-frame pixels."""

    bbox_uv_px: Annotated[list[float], Field(min_length=4, max_length=4)] = Field(
        description="the detection's box x1, y1, x2, y2 in full-frame pixels")
    crop_uv_px: Annotated[list[int], Field(min_length=4, max_length=4)] = Field(
        description="the frame region the JPEG shows, x1, y1, x2, y2 in full-frame pixels (box + margin)")
    track_id: Annotated[int, Field(ge=0, lt=2**53)] | None = Field(None, description="camera-local DeepSORT id")
    label: Label
    score: Prob
    jpeg: bytes = Field(min_length=4, max_length=48 * 2**10)  # 16 fit the 1 MiB limit

    @model_validator(mode="after")
    def _box(self) -> CameraCrop:
        x1, y1, x2, y2 = self.bbox_uv_px
        c1, r1, c2, r2 = self.crop_uv_px
        if not (x2 >= x1 and y2 >= y1 and c2 > c1 and r2 > r1):
            raise ValueError("bbox_uv_px / crop_uv_px must have x2 >= x1 and y2 >= y1 (crop: >)")
        if x1 < c1 - 1 or y1 < r1 - 1 or x2 > c2 + 1 or y2 > r2 + 1:
            raise ValueError("bbox_uv_px lies outside crop_uv_px")
        if self.jpeg[:3] != b"\xff\xd8\xff":
            raise ValueError("jpeg does not start with a JPEG marker")
        return self


class CameraSnapshot(_CameraMsg):
    """A camera agent's low-rate annotated snapshot: crops of one frame's detections (console)."""

    kind: Literal["camera_snapshot"] = "camera_snapshot"
    crops: Annotated[list[CameraCrop], Field(max_length=16)]

    @model_validator(mode="after")
    def _inside(self) -> CameraSnapshot:
        w, h = _image_size(self.image_size_px)
        for i, c in enumerate(self.crops):
            c1, r1, c2, r2 = c.crop_uv_px
            if c1 < 0 or r1 < 0 or c2 > w or r2 > h:
                raise ValueError(f"crops.{i}.crop_uv_px lies outside the {w}x{h} image")
        return self


class RadarDwell(_Msg):
    """One FMCW dwell: complex beat samples with the metadata needed to process them.

    ``samples`` holds little-endian complex64 values, C order, shape
    (rx channels, chirps, samples per chirp) = ``shape``.
    """

    schema_version: Version = SCHEMA_VERSION
    kind: Literal["radar_dwell"] = "radar_dwell"
    radar_id: Ident
    stamp_ns: StampNs
    seq: Annotated[int, Field(ge=0, lt=2**63)]
    carrier_hz: Annotated[float, Field(gt=1e8, lt=3e11)]
    bandwidth_hz: Annotated[float, Field(gt=1e6, lt=1e10)]
    chirp_duration_s: Annotated[float, Field(gt=0, lt=1e-2)]
    chirp_interval_s: Annotated[float, Field(gt=0, lt=1e-1)]
    sample_rate_hz: Annotated[float, Field(gt=1e3, lt=1e10)]
    range_offset_m: Annotated[float, Field(ge=0, le=1e5)] = 0.0
    rx_positions_m: Annotated[list[Vec2], Field(min_length=1, max_length=64)]
    boresight_az_rad: Annotated[float, Field(ge=-7, le=7)] = 0.0
    boresight_el_rad: Annotated[float, Field(ge=-1.5708, le=1.5708)] = 0.0
    position_enu_m: Vec3 = [0.0, 0.0, 0.0]
    noise_power_w: Annotated[float, Field(ge=0)] | None = None
    shape: Annotated[list[Annotated[int, Field(ge=1, le=65536)]], Field(min_length=3, max_length=3)]
    samples: bytes = Field(max_length=64 * 2**20)

    @model_validator(mode="after")
    def _shape(self) -> "RadarDwell":
        n = self.shape[0] * self.shape[1] * self.shape[2]
        if len(self.samples) != 8 * n:
            raise ValueError(f"samples holds {len(self.samples)} bytes; shape {self.shape} needs {8 * n}")
        if self.shape[0] != len(self.rx_positions_m):
            raise ValueError("shape[0] must equal the number of rx_positions_m")
        if self.chirp_interval_s < self.chirp_duration_s:
            raise ValueError("chirp_interval_s must be at least chirp_duration_s")
        return self


class FusedTrack(_Msg):
    track_id: Annotated[int, Field(ge=0, lt=2**53)]
    stamp_ns: StampNs
    p_enu_m: Vec3 | None = None
    cov_enu_m2: Mat3 | None = None
    ray_origin_enu_m: Vec3 | None = Field(None, description="for a single-camera track: ray origin")
    ray_dir_enu: Vec3 | None = Field(None, description="for a single-camera track: unit ray direction")
    v_enu_mps: Vec3 | None = None
    label: Label
    class_scores: ClassScores = Field(description="the newest window's fused class scores (the rule's output)")
    rule: Literal["max", "min", "mean", "product", "recall", "accuracy"]
    sensors: Annotated[list[Ident], Field(max_length=256)]
    state: Literal["tentative", "confirmed", "lost"]
    belief: ClassScores = Field({}, description="the track's class belief over time (label source; empty: no class yet)")
    zones: Annotated[list[Ident], Field(max_length=64)] = Field([], description="v3: zones the track is inside")


class TrackList(_Msg):
    schema_version: Version = SCHEMA_VERSION
    kind: Literal["track_list"] = "track_list"
    site: Ident
    stamp_ns: StampNs
    tracks: Annotated[list[FusedTrack], Field(max_length=4096)]


class Alert(_Msg):
    schema_version: Version = SCHEMA_VERSION
    kind: Literal["alert"] = "alert"
    site: Ident
    alert_id: Annotated[int, Field(ge=0, lt=2**53)]
    track_id: Annotated[int, Field(ge=0, lt=2**53)]
    event: AlertEvent
    stamp_ns: StampNs = Field(description="capture time of the newest contributing measurement")
    published_ns: StampNs = Field(description="wall time the fusion service published the alert")
    p_enu_m: Vec3 | None = None
    cov_enu_m2: Mat3 | None = None
    ray_origin_enu_m: Vec3 | None = None
    ray_dir_enu: Vec3 | None = None
    v_enu_mps: Vec3 | None = None
    label: Label
    confidence: Prob
    class_scores: ClassScores
    sensor_scores: dict[Ident, ClassScores] = {}
    rule: Literal["max", "min", "mean", "product", "recall", "accuracy"]
    sensors: Annotated[list[Ident], Field(max_length=256)]
    degraded: Annotated[list[Ident], Field(max_length=256)] = []
    belief: ClassScores = Field({}, description="the track's class belief over time (label source)")
    image_pairs: dict[Ident, Annotated[list[float], Field(min_length=4, max_length=4)]] = Field(
        {}, description="camera id -> [u_det, v_det, u_proj, v_proj] px: detection vs radar projected (Table 1)")
    # -- version 3: where, in the coordinates people use; zones, rules, severity; ack/escalation
    lat_deg: Annotated[float, Field(ge=-90, le=90)] | None = Field(None, description="WGS84 latitude, degrees")
    lon_deg: Annotated[float, Field(ge=-180, le=180)] | None = Field(None, description="WGS84 longitude, degrees east")
    alt_m: Annotated[float, Field(ge=-1e5, le=1e6)] | None = Field(None, description="height above the WGS84 ellipsoid, m")
    ref_name: Ident | None = Field(None, description="reference point of ref_range_m / ref_bearing_deg")
    ref_range_m: Annotated[float, Field(ge=0, le=1e7)] | None = Field(None, description="horizontal range from it, m")
    ref_bearing_deg: Annotated[float, Field(ge=0, lt=360)] | None = Field(
        None, description="bearing from it, degrees clockwise from true north")
    zones: Annotated[list[Ident], Field(max_length=64)] = Field([], description="zones the track is inside")
    zone: Ident | None = Field(None, description="zone_* events: the zone the event is about")
    zone_rule: Ident | None = Field(None, description="the zone rule that fired (zone_enter, zone_dwell, escalate)")
    severity: Severity | None = Field(None, description="always set by a v3 producer; None only in v1/v2 alerts")
    p_inside: Prob | None = Field(None, description="zone_* events: probability that the track is inside the zone")
    possible: bool = Field(False, description="bearing-only track whose ray segment is only partly inside")
    eta_s: Annotated[float, Field(ge=0, le=1e6)] | None = Field(None, description="zone_approach: time to entry, s")
    allowed: Ident | None = Field(None, description="the allow-list entry (authorised flight) that matched")
    about_alert_id: Annotated[int, Field(ge=0, lt=2**53)] | None = Field(
        None, description="ack / escalate: the alert acknowledged or re-notified")
    ack_by: OperatorName | None = Field(None, description="ack: who acknowledged")
    ack_note: Note | None = Field(None, description="ack: the operator's note")
    renotify: Annotated[int, Field(ge=0, le=1_000_000)] = Field(0, description="escalate: re-notification number")

    @field_validator("p_enu_m")
    @classmethod
    def _coords(cls, v):
        return None if v is None else _finite_coords(v)

    @model_validator(mode="after")
    def _v3_fields_need_v3(self) -> "Alert":
        if self.schema_version < 3 and (self.severity is not None or self.zones or self.event not in ("new", "update",
                                                                                                     "lost")):
            raise ValueError(f"a version-{self.schema_version} alert cannot carry version-3 fields or events")
        return self


class AlertAck(_Msg):
    """An operator's acknowledgement of one alert, put on ``uavfuse/<site>/fusion/ack`` (v3)."""

    schema_version: Version = SCHEMA_VERSION
    kind: Literal["alert_ack"] = "alert_ack"
    site: Ident
    alert_id: Annotated[int, Field(ge=0, lt=2**53)] = Field(description="the alert acknowledged")
    by: OperatorName = Field(description="operator name (who)")
    note: Note = ""
    request_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] = Field(
        description="the sender's id for this request; the ack result queryable answers by it")
    stamp_ns: StampNs = Field(description="wall time the operator acknowledged, ns since the Unix epoch")
