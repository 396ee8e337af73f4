"""Zone alerts built without re-validation (services.fusion.alert_build): the same model as Alert(**fields), or the slow way."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from common.codec import encode
from common.messages import Alert
from services.fusion.alert_build import TrustedAlerts

FIELDS = dict(
    site="demo", alert_id=41, track_id=7, event="zone_dwell", stamp_ns=1_700_000_000_000_000_000,
    published_ns=1_700_000_000_120_000_000, label="quadrotor", confidence=0.9996124941123957,
    class_scores={"helicopter": 0.075, "quadrotor": 0.9, "bird": 0.075}, sensor_scores={}, rule="max",
    sensors=["r0-cam", "r0-radar", "r1-cam", "r10-radar"], degraded=["r2-cam"],
    belief={"helicopter": 0.000193, "quadrotor": 0.9996, "bird": 0.000193}, image_pairs={}, zones=["z1", "z2"],
    v_enu_mps=[-1.19, 8.07, -0.05], p_enu_m=[45.65, 34.33, -0.0],
    cov_enu_m2=[0.004, 8.5e-05, -0.000115, 8.5e-05, 0.0039, -8.9e-05, -0.000115, -8.9e-05, 0.0027],
    lat_deg=51.5003086, lon_deg=-0.1193425, alt_m=69.41, ref_name="z1", ref_range_m=16.73, ref_bearing_deg=90.48,
    zone="z1", zone_rule="loiter", severity="critical", p_inside=1.0, possible=False, eta_s=None, allowed=None)

# per field, values at and past the schema's limits, of a type pydantic converts, or plainly wrong
EDGES = {
    "alert_id": [0, 2 ** 53 - 1, 2 ** 53, -1, True, 3.0, np.int64(4)],
    "stamp_ns": [0, 2 ** 63 - 1, 2 ** 63, -5, np.int64(9)],
    "event": ["escalate", "zone_exit", "nope", 3],
    "label": ["unknown", "drone", None],
    "confidence": [0.0, 1.0, 1.0000001, -0.0, math.nan, math.inf, 1, np.float64(0.5)],
    "class_scores": [{}, {"airplane": 1.0}, {"car": 0.5}, {"bird": math.nan}, {"bird": 1}, {"bird": 1.5}, [0.5]],
    "sensor_scores": [{"r0-cam": {"bird": 0.5}}],
    "image_pairs": [{"r0-cam": [1.0, 2.0, 3.0, 4.0]}],
    "sensors": [[], ["a b"], ["x" * 33], ["x" * 32], ["ok\n"], [3], ["s"] * 257, ("r0-cam",)],
    "degraded": [["bad id"], ["r9-cam"]],
    "zones": [["z"] * 65, ["z"] * 64, ["zone one"]],
    "p_enu_m": [None, [1e6, -1e6, 0.0], [1e6 + 1, 0.0, 0.0], [0.0, math.nan, 0.0], [0.0, 0.0], [1, 2.0, 3.0],
                [1e308, 1e308, 0.0]],
    "cov_enu_m2": [None, [0.0] * 8, [math.inf] + [0.0] * 8, [-1.0] + [0.0] * 8],
    "v_enu_mps": [[0.0, 0.0, -math.inf], (0.0, 0.0, 0.0)],
    "lat_deg": [90.0, 90.5, -90.0, None, 45],
    "lon_deg": [180.0, -180.1],
    "alt_m": [-1e5, 1e6, 1e6 + 1],
    "ref_name": [None, "origin", "a/b"],
    "ref_range_m": [0.0, -0.1, 1e7, 1e7 + 1],
    "ref_bearing_deg": [0.0, 359.99, 360.0, -0.01],
    "zone": [None, "z" * 33],
    "severity": ["info", None, "loud"],
    "p_inside": [None, 0.0, 1.0, 1.01, math.nan],
    "possible": [True, 1, None],
    "eta_s": [0.0, 1e6, 1e6 + 0.5, -1.0, math.inf],
    "allowed": ["police", "no way"],
    "about_alert_id": [None, 0, -1, 2 ** 53],
    "renotify": [0, 1_000_000, 1_000_001, -1, False],
    "ack_by": [None, "Jane"],
    "schema_version": [3, 2],
    "kind": ["alert", "alert_ack"],
}


def _same(a: Alert, b: Alert) -> bool:
    return (a == b and list(a.__dict__) == list(b.__dict__) and a.model_fields_set == b.model_fields_set
            and encode(a) == encode(b) and a.model_dump_json() == b.model_dump_json())


def test_a_zone_alert_is_built_directly_and_is_the_validated_model():
    t = TrustedAlerts(["demo", "r0-cam"])
    got = t.build(dict(FIELDS))
    assert t.fast == 1 and t.slow == 0
    assert _same(got, Alert(**FIELDS))


@pytest.mark.parametrize("name", sorted(EDGES))
def test_every_value_the_checks_let_through_validates_to_the_same_model_and_the_rest_go_the_slow_way(name):
    fast_seen = slow_seen = 0
    for value in EDGES[name]:
        fields = {**FIELDS, name: value}
        t = TrustedAlerts()
        try:
            want = Alert(**fields)
        except ValidationError:
            want = None
        if t.trusted(fields):
            fast_seen += 1
            assert want is not None, (name, value)  # the checks never pass what the schema refuses
            assert _same(t.build(dict(fields)), want)
        else:
            slow_seen += 1
            if want is None:
                with pytest.raises(ValidationError):
                    t.build(dict(fields))
            else:
                assert _same(t.build(dict(fields)), want) and t.slow == 1
    assert slow_seen  # each field's list holds something the checks refuse


def test_missing_or_unknown_fields_go_the_slow_way():
    t = TrustedAlerts()
    assert not t.trusted({k: v for k, v in FIELDS.items() if k != "zones"})  # a mutable default: must be given
    assert not t.trusted({k: v for k, v in FIELDS.items() if k != "site"})
    assert not t.trusted({**FIELDS, "colour": "red"})
    with pytest.raises(ValidationError):
        t.build({**FIELDS, "colour": "red"})
