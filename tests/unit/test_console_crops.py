"""Which camera crop the console shows for a fusion track (services/console/crops.py), and the
bridge's handling of snapshot payloads (garbage refused and counted)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from common import keys
from common.bus import Received
from common.codec import encode
from common.config import load_site
from common.messages import CameraCrop, CameraSnapshot
from common.sensors import build_cameras
from services.console.bridge import Bridge
from services.console.crops import GATE_PX, CropStore, box_distance_px
from services.console.state import ConsoleState
from tests.conftest import SITES

S = 10**9
T0 = 1_700_000_000 * S
JPEG = cv2.imencode(".jpg", np.full((20, 20, 3), 128, np.uint8))[1].tobytes()


@pytest.fixture(scope="module")
def cams():
    return build_cameras(load_site(SITES / "demo.toml"))


def point_in_view(cam, range_m=150.0):
    return cam.position_enu_m + range_m * cam.optical_axis_enu


def edge_uv(cam, p):
    return cam.project(np.asarray(p, float).reshape(1, 3))[0][0] + 0.5


def crop(cx, cy, half=10.0, track_id=None, label="quadrotor"):
    box = [cx - half, cy - half, cx + half, cy + half]
    return CameraCrop(bbox_uv_px=box, crop_uv_px=[int(box[0]) - 5, int(box[1]) - 5, int(box[2]) + 6, int(box[3]) + 6],
                      track_id=track_id, label=label, score=0.9, jpeg=JPEG)


def snapshot(camera_id, stamp_ns, crops, seq=0, image_size_px=(1280, 720), site="demo", rooftop=None):
    roof = rooftop or camera_id.split("-")[0]
    return CameraSnapshot(site=site, rooftop=roof, camera_id=camera_id, stamp_ns=stamp_ns, seq=seq,
                          image_size_px=list(image_size_px), crops=crops)


def rec(p, sensors, t_ns=T0, v=None):
    return {"id": 1, "p": list(map(float, p)), "v": v, "t_ns": t_ns, "sensors": sensors, "label": "quadrotor"}


def test_box_distance_is_zero_inside():
    assert box_distance_px((5, 5), (0, 0, 10, 10)) == 0.0
    assert box_distance_px((13, 14), (0, 0, 10, 10)) == 5.0


def test_the_crop_whose_box_holds_the_projection_wins_over_a_nearer_centre(cams):
    cam = cams["west-cam1"]
    p = point_in_view(cam)
    u, v = edge_uv(cam, p)
    store = CropStore(cams)
    # a small box whose centre is 6 px away but does not hold the point, and a big one that holds it
    store.add(snapshot("west-cam1", T0, [crop(u + 6, v + 6, half=3, track_id=1), crop(u + 15, v, half=20, track_id=2)]),
              T0)
    got = store.match(rec(p, ["west-cam1", "west-radar"]), T0 + S)
    assert got.track_id == 2 and got.camera_id == "west-cam1"
    j = store.match_json(rec(p, ["west-cam1"]), T0 + S)
    assert j["camera_track_id"] == 2 and j["age_s"] == 1.0 and j["jpeg_data_url"].startswith("data:image/jpeg;base64,")


def test_no_crop_far_from_the_projection_or_from_a_camera_not_seeing_the_track(cams):
    cam = cams["west-cam1"]
    p = point_in_view(cam)
    u, v = edge_uv(cam, p)
    store = CropStore(cams)
    store.add(snapshot("west-cam1", T0, [crop(u + GATE_PX + 30, v, track_id=4)]), T0)
    assert store.match(rec(p, ["west-cam1"]), T0) is None  # outside the gate
    store.add(snapshot("west-cam1", T0 + 1, [crop(u, v, track_id=5)]), T0)
    assert store.match(rec(p, ["west-cam1"]), T0).track_id == 5
    assert store.match(rec(p, ["east-cam1", "west-radar"]), T0) is None  # the track's sensors say who sees it
    assert store.match(rec(p, ["west-cam1"]), T0 + 11 * S) is None  # older than max_age_s


def test_the_newest_camera_wins_and_motion_is_extrapolated_to_the_crop_stamp(cams):
    west, west2 = cams["west-cam1"], cams["west-cam2"]
    # a point both west cameras see (between their axes)
    p = west.position_enu_m + 150.0 * (west.optical_axis_enu + west2.optical_axis_enu) / 2
    assert west.in_view(p.reshape(1, 3))[0] and west2.in_view(p.reshape(1, 3))[0]
    store = CropStore(cams)
    store.add(snapshot("west-cam1", T0, [crop(*edge_uv(west, p), track_id=1)]), T0)
    store.add(snapshot("west-cam2", T0 + S // 2, [crop(*edge_uv(west2, p), track_id=8)]), T0)
    assert store.match(rec(p, ["west-cam1", "west-cam2"]), T0 + S).camera_id == "west-cam2"
    # the track moved 40 m/s for 1 s since the crop: projected back to the crop's stamp it still matches
    v = [0.0, 0.0, 40.0]
    later = p + np.array(v)
    assert store.match(rec(later, ["west-cam1"], t_ns=T0 + S), T0 + S) is None  # not extrapolated: too far
    assert store.match(rec(later, ["west-cam1"], t_ns=T0 + S, v=v), T0 + S).track_id == 1


def test_a_bearing_only_track_is_matched_along_its_ray(cams):
    cam = cams["north-cam1"]
    p = point_in_view(cam, 300.0)
    d = (p - cam.position_enu_m) / np.linalg.norm(p - cam.position_enu_m)
    store = CropStore(cams)
    store.add(snapshot("north-cam1", T0, [crop(*edge_uv(cam, p))]), T0)
    r = {"id": 3, "p": None, "ray": [list(cam.position_enu_m), list(d)], "t_ns": T0, "sensors": ["north-cam1"]}
    got = store.match(r, T0)
    assert got is not None and got.track_id is None


def test_per_camera_track_crops_are_kept_and_bounded(cams):
    store = CropStore(cams, per_camera=3)
    for k in range(5):
        store.add(snapshot("west-cam1", T0 + k, [crop(100 + 30 * k, 100, track_id=k)], seq=k), T0)
    assert sorted(store._crops["west-cam1"]) == [2, 3, 4]
    store.add(snapshot("west-cam1", T0, [crop(500, 100, track_id=4)]), T0)  # older than what is kept: ignored
    assert store._crops["west-cam1"][4].stamp_ns == T0 + 4
    assert not store.add(snapshot("west-cam9", T0, []), T0) and store.counts["unknown_camera"] == 1


def test_a_crop_of_a_resized_frame_is_matched_in_the_frames_pixels(cams):
    cam = cams["west-cam1"]  # model 1280 x 720; the agent's frames are 640 x 360
    # up and left of the image centre: inside the 640 x 360 frame both at the model's pixel and at half of it
    p = point_in_view(cam, 150.0) - 40.0 * np.cross(cam.optical_axis_enu, [0.0, 0.0, 1.0]) + [0.0, 0.0, 20.0]
    u, v = edge_uv(cam, p)
    assert u / 2 > 2 * GATE_PX and 30 < v < 340 and u < 620  # model and frame pixels far apart
    store = CropStore(cams)
    store.add(snapshot("west-cam1", T0, [crop(u / 2, v / 2, half=5, track_id=3)], image_size_px=(640, 360)), T0)
    assert store.match(rec(p, ["west-cam1"]), T0).track_id == 3
    store = CropStore(cams)
    store.add(snapshot("west-cam1", T0, [crop(u, v, half=5, track_id=4)], image_size_px=(640, 360)), T0)
    assert store.match(rec(p, ["west-cam1"]), T0) is None  # a box at the model's pixel is elsewhere in that frame


@pytest.mark.parametrize("skew_s", [-60.0, 60.0])
def test_crops_age_by_the_consoles_receive_time_whatever_the_cameras_clock(cams, skew_s):
    cam = cams["west-cam1"]
    p = point_in_view(cam)
    u, v = edge_uv(cam, p)
    skew = int(skew_s * S)
    store = CropStore(cams, max_age_s=10.0)
    store.add(snapshot("west-cam1", T0 + skew, [crop(u, v, track_id=1)]), T0)  # stamped on a clock 60 s off
    r = rec(p, ["west-cam1"], t_ns=T0 + skew)
    j = store.match_json(r, T0 + 2 * S)
    assert j is not None and j["age_s"] == 2.0  # a camera behind still shows its crop
    store.expire(T0 + 9 * S)
    assert store.match(r, T0 + 9 * S) is not None
    store.expire(T0 + 11 * S)
    assert store.match(r, T0 + 11 * S) is None and not store._crops["west-cam1"]  # one ahead still expires


def test_a_kept_crop_older_than_the_keep_time_is_replaced_whatever_its_stamp(cams):
    store = CropStore(cams, max_age_s=10.0)
    store.add(snapshot("west-cam1", T0 + 60 * S, [crop(100, 100, track_id=1)]), T0)  # the camera's clock was ahead
    store.add(snapshot("west-cam1", T0 + 59 * S, [crop(110, 100, track_id=1)]), T0 + 5 * S)  # kept: capture order
    assert store._crops["west-cam1"][1].stamp_ns == T0 + 60 * S
    store.add(snapshot("west-cam1", T0 + 2 * S, [crop(120, 100, track_id=1)]), T0 + 11 * S)  # clock set right
    assert store._crops["west-cam1"][1].stamp_ns == T0 + 2 * S


class Hub:
    def __init__(self):
        self.sent = []

    def broadcast(self, m):
        self.sent.append(m)


def test_the_bridge_refuses_garbage_snapshots_and_keeps_good_ones(cams):
    state = ConsoleState(crops=CropStore(cams))
    site = load_site(SITES / "demo.toml")
    bridge = Bridge(None, "demo", [(c.rooftop, "camera", c.id) for c in site.cameras], state, Hub())
    key = keys.snapshot("demo", "west", "west-cam1")
    good = encode(snapshot("west-cam1", T0, [crop(200, 200, track_id=1)]))
    spoof = encode(snapshot("east-cam1", T0, [crop(200, 200, track_id=1)]))
    other_site = encode(snapshot("west-cam1", T0, [crop(200, 200, track_id=1)], site="other"))
    other_roof = encode(snapshot("west-cam1", T0, [crop(200, 200, track_id=1)], rooftop="east"))
    unknown = encode(snapshot("west-cam9", T0, [crop(200, 200, track_id=1)]))
    items = [("snapshot", Received(key, b"\x93garbage", T0)), ("snapshot", Received(key, good[:-3], T0)),
             ("snapshot", Received(key, spoof, T0)), ("snapshot", Received("uavfuse/demo/we.st/camera/x/snapshot", good, T0)),
             ("snapshot", Received(key, other_site, T0)),
             ("snapshot", Received(keys.snapshot("demo", "east", "west-cam1"), other_roof, T0)),  # key and payload agree
             ("snapshot", Received(keys.snapshot("demo", "west", "west-cam9"), unknown, T0)),
             ("snapshot", Received(key, good, T0))]
    bridge.handle(items, T0)
    assert bridge.rejects.as_dict() == {"malformed": 2, "key_mismatch": 1, "bad_key": 1, "site_mismatch": 1,
                                        "rooftop_mismatch": 1, "unknown_camera": 1}
    assert list(state.crops._crops) == ["west-cam1"] and state.crops.counts["snapshots"] == 1


def test_the_track_detail_carries_the_matched_crop(cams):
    from common.messages import FusedTrack, TrackList

    cam = cams["east-cam1"]
    p = point_in_view(cam)
    state = ConsoleState(crops=CropStore(cams))
    t = FusedTrack(track_id=7, stamp_ns=T0, p_enu_m=list(map(float, p)), label="quadrotor",
                   class_scores={"quadrotor": 0.9}, rule="max", sensors=["east-cam1", "east-radar"], state="confirmed")
    state.on_tracks(TrackList(site="demo", stamp_ns=T0, tracks=[t]), T0)
    assert state.track_detail(7, T0)["crop"] is None  # no snapshot yet
    state.crops.add(snapshot("east-cam1", T0, [crop(*edge_uv(cam, p), track_id=12)]), T0)
    c = state.track_detail(7, T0 + S // 2)["crop"]
    assert c["camera_id"] == "east-cam1" and c["camera_track_id"] == 12 and c["age_s"] == 0.5
