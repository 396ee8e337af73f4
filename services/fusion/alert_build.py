"""Zone and escalation alerts built without pydantic's per-call validation where checks prove it redundant.

``Alert(**fields)`` validates every field, ~40 us for a zone alert (most of it the identifier
pattern run over each of the ~40 sensor ids). The fields of a zone alert are computed by
fusion itself from validated inputs (the site file's identifiers, the tracks' floats), so
:meth:`TrustedAlerts.build` checks each value against a condition that implies the schema's
constraint on that field, and only then makes the model directly: the same ``__dict__`` (every
field, in the schema's order, defaults for those not given), the same fields-set, no extra or
private values, i.e. the model ``Alert(**fields)`` returns, encoded to the same bytes. The
conditions: strings are identifiers the schema's own ``Ident`` accepted (each distinct one checked
once); ints and floats by exact type (``int`` / ``float``: anything pydantic would convert goes the
slow way) and range, floats finite; literals by membership; lists and maps by type and length, their
items likewise; fields with a mutable default (lists, maps) must be given, and ``sensor_scores``,
``image_pairs``, ``ack_by`` and ``ack_note`` must be empty (a zone alert carries none). Anything
else (a NaN from a diverged track, an unknown field, an out-of-range time to entry) goes through
``Alert(**fields)``, which raises or converts exactly as before. Outside input never comes here:
decoding stays :func:`common.codec.decode`.
"""

from __future__ import annotations

import math
import typing

from pydantic import ConfigDict, TypeAdapter, ValidationError

from common.messages import ALERT_EVENTS, CLASSES, SEVERITIES, Alert, Ident

__all__ = ["TrustedAlerts"]

_IDENT = TypeAdapter(Ident, config=ConfigDict(strict=True))
_MAX_IDS = 4096  # identifiers remembered as checked (a site has tens)
_LABELS = frozenset(typing.get_args(Alert.model_fields["label"].annotation))
_RULES = frozenset(typing.get_args(Alert.model_fields["rule"].annotation))
_EVENTS, _SEVERITIES, _CLASSES = frozenset(ALERT_EVENTS), frozenset(SEVERITIES), frozenset(CLASSES)
_U53, _U63 = 2 ** 53, 2 ** 63


def _int(lo: int, hi_excl: int, optional: bool = False):
    return lambda v, _ids: (v is None and optional) or (type(v) is int and lo <= v < hi_excl)


def _float(lo: float, hi: float, optional: bool = True, hi_open: bool = False):
    if hi_open:
        return lambda v, _ids: (v is None and optional) or (type(v) is float and lo <= v < hi)
    return lambda v, _ids: (v is None and optional) or (type(v) is float and lo <= v <= hi)  # NaN fails both


def _vec(n: int, bound: float = math.inf):
    def ok(v, _ids) -> bool:
        if v is None:
            return True
        if type(v) is not list or len(v) != n or not all(type(x) is float for x in v):
            return False
        return math.isfinite(sum(v)) and max(v) <= bound and min(v) >= -bound  # a NaN or inf makes the sum so
    return ok


def _scores(v, _ids) -> bool:
    return type(v) is dict and all(type(k) is str and k in _CLASSES and type(x) is float and 0.0 <= x <= 1.0
                                   for k, x in v.items())


def _id_list(max_n: int):
    return lambda v, ids: type(v) is list and len(v) <= max_n and all(ids(s) for s in v)


def _id(optional: bool):
    return lambda v, ids: (v is None and optional) or ids(v)


_CHECKS = {
    "schema_version": lambda v, _ids: type(v) is int and v == 3,
    "kind": lambda v, _ids: v == "alert",
    "site": _id(False),
    "alert_id": _int(0, _U53), "track_id": _int(0, _U53),
    "event": lambda v, _ids: type(v) is str and v in _EVENTS,
    "stamp_ns": _int(0, _U63), "published_ns": _int(0, _U63),
    "p_enu_m": _vec(3, 1e6), "cov_enu_m2": _vec(9), "ray_origin_enu_m": _vec(3), "ray_dir_enu": _vec(3),
    "v_enu_mps": _vec(3),
    "label": lambda v, _ids: type(v) is str and v in _LABELS,
    "confidence": _float(0.0, 1.0, optional=False),
    "class_scores": _scores,
    "sensor_scores": lambda v, _ids: type(v) is dict and not v,
    "rule": lambda v, _ids: type(v) is str and v in _RULES,
    "sensors": _id_list(256), "degraded": _id_list(256),
    "belief": _scores,
    "image_pairs": lambda v, _ids: type(v) is dict and not v,
    "lat_deg": _float(-90.0, 90.0), "lon_deg": _float(-180.0, 180.0), "alt_m": _float(-1e5, 1e6),
    "ref_name": _id(True),
    "ref_range_m": _float(0.0, 1e7), "ref_bearing_deg": _float(0.0, 360.0, hi_open=True),
    "zones": _id_list(64),
    "zone": _id(True), "zone_rule": _id(True),
    "severity": lambda v, _ids: v is None or (type(v) is str and v in _SEVERITIES),
    "p_inside": _float(0.0, 1.0),
    "possible": lambda v, _ids: type(v) is bool,
    "eta_s": _float(0.0, 1e6),
    "allowed": _id(True),
    "about_alert_id": _int(0, _U53, optional=True),
    "ack_by": lambda v, _ids: v is None, "ack_note": lambda v, _ids: v is None,
    "renotify": _int(0, 1_000_001),
}
if set(_CHECKS) != set(Alert.model_fields):  # a field added to the schema needs its check here
    raise RuntimeError("alert_build: the checks and Alert's fields differ: "
                       f"{sorted(set(_CHECKS) ^ set(Alert.model_fields))}")


class TrustedAlerts:
    """``build(fields)``: the :class:`Alert` ``Alert(**fields)`` makes, directly when every check passes.

    identifiers : strings known to be used (sensor, rooftop, zone, rule, allow-entry and site
    names); each is checked against the schema's ``Ident`` here, others on first sight.
    """

    def __init__(self, identifiers=()):
        self._ids: set[str] = set()
        self.fast = self.slow = 0  # alerts built each way (for tests and the benchmark's notes)
        for s in identifiers:
            self.ident_ok(s)
        fields = Alert.model_fields
        self._required = frozenset(n for n, f in fields.items() if f.is_required())
        self._mutable = frozenset(n for n, f in fields.items()
                                  if not f.is_required() and isinstance(f.default, (list, dict, set)))
        # every field in the schema's order; required ones are always given, mutable defaults must be
        self._defaults = {n: (None if f.is_required() or n in self._mutable else f.default) for n, f in fields.items()}

    def ident_ok(self, s) -> bool:
        """Whether ``s`` is a string the schema's ``Ident`` accepts (remembered once checked)."""
        if type(s) is not str:
            return False
        if s in self._ids:
            return True
        try:
            _IDENT.validate_python(s)
        except ValidationError:
            return False
        if len(self._ids) < _MAX_IDS:
            self._ids.add(s)
        return True

    def trusted(self, fields: dict) -> bool:
        """Whether every value of ``fields`` passes its check (module docstring)."""
        keys = fields.keys()
        if not (self._required <= keys and self._mutable <= keys):
            return False
        ids = self.ident_ok
        for name, v in fields.items():
            check = _CHECKS.get(name)
            if check is None or not check(v, ids):
                return False
        return True

    def build(self, fields: dict) -> Alert:
        """The alert of ``fields`` (a fresh dict the model may keep: its lists and maps are not copied)."""
        if not self.trusted(fields):
            self.slow += 1
            return Alert(**fields)
        values = dict(self._defaults)
        values.update(fields)  # keys keep the schema's order
        m = Alert.__new__(Alert)
        object.__setattr__(m, "__dict__", values)
        object.__setattr__(m, "__pydantic_fields_set__", set(fields))
        object.__setattr__(m, "__pydantic_extra__", None)
        object.__setattr__(m, "__pydantic_private__", None)
        self.fast += 1
        return m
