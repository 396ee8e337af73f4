"""The latest camera crops (``CameraSnapshot``) and which one shows a fusion track (pure; no I/O).

:class:`CropStore` keeps, per camera, the newest crop of each camera-local track id (and the
newest snapshot's untracked crops), at most ``per_camera`` per camera, forgotten after
``max_age_s`` after the console received them (``received_ns``, the console's clock: a camera's
clock may be off). Times are wall-clock ns since the epoch (the snapshot's ``stamp_ns`` is the
frame's capture time, the camera's clock). Between snapshots of one camera the capture order
decides which crop of a camera track is kept, but only among crops received within
``max_age_s`` (an older kept crop is replaced whatever its stamp). Boxes are edge coordinates
in the message's full-frame pixels (``bbox_uv_px`` of an image ``image_size_px``, which may be
a resized copy of the camera model's image: the projection is scaled to it, as fusion does).

Matching rule (:meth:`CropStore.match`): a fusion track's crop comes from a camera in the
track's ``sensors`` (the sensors fusion used recently). For each stored crop of those
cameras, the track is projected into that camera (:class:`common.camera_model.PinholeCamera`
of the site) at the crop's capture time: ``p_enu_m + v_enu_mps * dt`` (``dt`` clipped to
+-2 s), or, for a bearing-only track, a point 1 km along its ray. The crop is a candidate
when the projected pixel lies inside its box or within ``max(GATE_PX, the box's longer
side)`` of it. Of the candidates the newest wins (the camera that saw the track most
recently: by the console's receive time, then the capture time); within one frame, the one
nearest the projection (0 inside the box), then the one whose box centre is nearest. No
candidate: no crop (the panel says so). The alerts' ``image_pairs`` are not used: only
``new`` / ``update`` alerts carry them, as of the alert, while the projection works for every
track list.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass

import numpy as np

from common.camera_model import EDGE_TO_UV_PX, resize_uv_px

__all__ = ["GATE_PX", "CropStore", "StoredCrop", "box_distance_px"]

GATE_PX = 48.0  # farthest projection from a box that still names it (or the box's longer side)
MAX_DT_S = 2.0  # extrapolation limit between a track's stamp and a crop's
RAY_POINT_M = 1000.0


@dataclass(frozen=True)
class StoredCrop:
    camera_id: str
    stamp_ns: int
    seq: int
    bbox_uv_px: tuple[float, float, float, float]
    crop_uv_px: tuple[int, int, int, int]
    track_id: int | None  # camera-local DeepSORT id
    label: str
    score: float
    jpeg: bytes
    received_ns: int  # the console's clock
    image_size_px: tuple[int, int]  # the frame whose pixels bbox_uv_px are in


def box_distance_px(edge_xy, bbox_uv_px) -> float:
    """Distance, px, from an edge-coordinate point to a box (0 inside it)."""
    x, y = edge_xy
    x1, y1, x2, y2 = bbox_uv_px
    return float(np.hypot(max(x1 - x, 0.0, x - x2), max(y1 - y, 0.0, y - y2)))


class CropStore:
    """Newest crops per camera and camera track; :meth:`match` names one for a fusion track."""

    def __init__(self, cameras: dict, per_camera: int = 64, max_age_s: float = 10.0):
        self.cameras = cameras  # camera id -> PinholeCamera
        self.per_camera, self.max_age_ns = int(per_camera), int(max_age_s * 1e9)
        self._crops: dict[str, dict] = {}  # camera id -> {track id or ("untracked", i): StoredCrop}
        self.counts = {"snapshots": 0, "unknown_camera": 0}

    def add(self, snap, now_ns: int) -> bool:
        """Keep a decoded :class:`common.messages.CameraSnapshot`; False for a camera not in the site."""
        if snap.camera_id not in self.cameras:
            self.counts["unknown_camera"] += 1
            return False
        self.counts["snapshots"] += 1
        mine = self._crops.setdefault(snap.camera_id, {})
        wh = (int(snap.image_size_px[0]), int(snap.image_size_px[1]))
        for k in [k for k in mine if isinstance(k, tuple)]:  # untracked crops: only the newest frame's
            del mine[k]
        for i, c in enumerate(snap.crops):
            key = c.track_id if c.track_id is not None else ("untracked", i)
            old = mine.get(key)
            if old is not None and old.stamp_ns > snap.stamp_ns and now_ns - old.received_ns <= self.max_age_ns:
                continue
            mine.pop(key, None)  # re-insert: the dict's order is the age order
            mine[key] = StoredCrop(snap.camera_id, int(snap.stamp_ns), int(snap.seq), tuple(c.bbox_uv_px),
                                   tuple(c.crop_uv_px), c.track_id, c.label, float(c.score), bytes(c.jpeg), now_ns,
                                   wh)
        while len(mine) > self.per_camera:
            del mine[next(iter(mine))]
        return True

    def expire(self, now_ns: int) -> None:
        for mine in self._crops.values():
            for k in [k for k, c in mine.items() if now_ns - c.received_ns > self.max_age_ns]:
                del mine[k]

    def _edge_xy(self, cam, rec: dict, stamp_ns: int, image_size_px):
        """The track's projection into ``cam`` at ``stamp_ns``, edge coordinates in an image of
        ``image_size_px`` (the camera model's image resized), or None."""
        if rec.get("p") is not None:
            dt = float(np.clip((stamp_ns - rec.get("t_ns", stamp_ns)) / 1e9, -MAX_DT_S, MAX_DT_S))
            p = np.asarray(rec["p"], float) + (np.asarray(rec["v"], float) * dt if rec.get("v") else 0.0)
        elif rec.get("ray") is not None:
            o, d = (np.asarray(x, float) for x in rec["ray"])
            p = o + RAY_POINT_M * d
        else:
            return None
        uv, front = cam.project(p.reshape(1, 3))
        if not front[0] or not np.all(np.isfinite(uv[0])):
            return None
        scale = np.asarray(image_size_px, float) / np.asarray(cam.image_size_px, float)  # message px per model px
        return resize_uv_px(uv[0], scale) - EDGE_TO_UV_PX

    def match(self, rec: dict, now_ns: int) -> StoredCrop | None:
        """The crop showing the track record ``rec`` (console track JSON), by the module's rule."""
        best, best_key = None, None
        for cam_id in rec.get("sensors") or []:
            cam, mine = self.cameras.get(cam_id), self._crops.get(cam_id)
            if cam is None or not mine:
                continue
            for c in mine.values():
                if now_ns - c.received_ns > self.max_age_ns:
                    continue
                xy = self._edge_xy(cam, rec, c.stamp_ns, c.image_size_px)
                if xy is None:
                    continue
                x1, y1, x2, y2 = c.bbox_uv_px
                d = box_distance_px(xy, c.bbox_uv_px)
                if d > max(GATE_PX, x2 - x1, y2 - y1):
                    continue
                key = (-c.received_ns, -c.stamp_ns, d, float(np.hypot(xy[0] - (x1 + x2) / 2, xy[1] - (y1 + y2) / 2)))
                if best_key is None or key < best_key:
                    best, best_key = c, key
        return best

    def match_json(self, rec: dict, now_ns: int) -> dict | None:
        """:meth:`match` as the track detail's ``crop`` (the JPEG as a data URL), or None."""
        c = self.match(rec, now_ns)
        if c is None:
            return None
        return {"camera_id": c.camera_id, "stamp_ns": c.stamp_ns, "age_s": round((now_ns - c.received_ns) / 1e9, 2),
                "bbox_uv_px": [round(v, 1) for v in c.bbox_uv_px], "crop_uv_px": list(c.crop_uv_px),
                "camera_track_id": c.track_id, "label": c.label, "score": round(c.score, 3),
                "jpeg_data_url": "data:image/jpeg;base64," + base64.b64encode(c.jpeg).decode("ascii")}
