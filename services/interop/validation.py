"""SAPIENT message checks from the standard's own field options (pure; no I/O).

The official .proto files mark fields ``is_mandatory``, ``is_ulid`` and ``is_uuid``
(``sapient_msg/proto_options.proto``) and oneofs ``is_mandatory``; :func:`check_message`
reads those options from the descriptors (once per message type, cached) and walks a
message: a mandatory field or oneof left unset is :class:`MissingMandatory`, a ULID or
UUID field that is not one is :class:`InvalidIdentifier`, a NaN/inf number or a value out
of range (latitude, longitude, a confidence outside 0-1, a negative error) is
:class:`InvalidValue`. A payload that parsed as a ``SapientMessage`` but carries fields
the schema does not have, or no content at all while carrying unknown fields, is
:class:`WrongMessageType` (another protobuf message fed to the wrong parser). Nothing here
is written by hand per message type except the few value ranges.
"""

from __future__ import annotations

import math
import re
import uuid
from functools import cache

from google.protobuf import unknown_fields
from google.protobuf.descriptor import FieldDescriptor

from services.interop.errors import (
    InvalidIdentifier,
    InvalidValue,
    MissingMandatory,
    WrongMessageType,
)
from services.interop.sapient_pb import proto_options_pb2 as po

__all__ = ["check_message", "is_ulid", "is_uuid", "mandatory_fields"]

_ULID = re.compile(r"^[0-7][0-9A-HJKMNP-TV-Z]{25}$")  # Crockford base32, 128 bits (first char <= 7)
_UUID = re.compile(r"^[0-9a-fA-F]{8}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{12}$")
_FLOATS = (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)
_STRING = FieldDescriptor.TYPE_STRING
_MESSAGE = FieldDescriptor.TYPE_MESSAGE
_LAT_LNG_DEG = 1  # LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M
_LAT_LNG_RAD = 2
_PROB_FIELDS = frozenset({"confidence", "detection_confidence", "ranking"})


def is_ulid(s: str) -> bool:
    return bool(_ULID.match(s.upper()))


def is_uuid(s: str) -> bool:
    if not _UUID.match(s):
        return False
    uuid.UUID(s)
    return True


def _opts(fd) -> po.ValidationOptions | None:
    o = fd.GetOptions()
    return o.Extensions[po.field_options] if o.HasExtension(po.field_options) else None


@cache
def _plan(desc) -> tuple:
    """(mandatory fields, ULID fields, UUID fields, mandatory oneofs, message fields, float fields)."""
    mand, ulid, uid, subs, floats = [], [], [], [], []
    for fd in desc.fields:
        o = _opts(fd)
        if o is not None:
            if o.is_mandatory:
                mand.append(fd)
            if o.is_ulid:
                ulid.append(fd)
            if o.is_uuid:
                uid.append(fd)
        if fd.type == FieldDescriptor.TYPE_MESSAGE:
            subs.append(fd)
        elif fd.type in _FLOATS:
            floats.append(fd)
    oneofs = []
    for od in desc.oneofs:
        oo = od.GetOptions()
        if oo.HasExtension(po.oneof_options) and oo.Extensions[po.oneof_options].is_mandatory:
            oneofs.append(od.name)
    return (tuple((fd.number, fd.name) for fd in mand), frozenset(fd.number for fd in ulid),
            frozenset(fd.number for fd in uid), tuple(oneofs), tuple(subs), tuple(floats))


def mandatory_fields(desc) -> list[str]:
    """Names of the fields and oneofs the standard marks mandatory in message type ``desc``."""
    mand, _u, _i, oneofs, _s, _f = _plan(desc)
    return [name for _n, name in mand] + list(oneofs)


def _walk(msg, path: str) -> None:
    mand, ulid, uid, oneofs, _subs, _floats = _plan(msg.DESCRIPTOR)
    present = msg.ListFields()  # (descriptor, value) of the set fields only: one C call
    if mand:
        have = [fd.number for fd, _ in present]
        for number, name in mand:
            if number not in have:
                raise MissingMandatory(f"{path}{name} is mandatory")
    for name in oneofs:
        if msg.WhichOneof(name) is None:
            raise MissingMandatory(f"{path}{name} (one of its fields) is mandatory")
    for fd, value in present:
        t = fd.type
        if t == _STRING:
            n = fd.number
            if n in ulid or n in uid:
                check, what = (is_ulid, "ULID") if n in ulid else (is_uuid, "UUID")
                for v in (value if fd.is_repeated else (value,)):
                    if not check(v):
                        raise InvalidIdentifier(f"{path}{fd.name} {v[:40]!r} is not a {what}")
        elif t == _MESSAGE:
            if fd.is_repeated:
                for i, sub in enumerate(value):
                    _walk(sub, f"{path}{fd.name}[{i}].")
            else:
                _walk(value, f"{path}{fd.name}.")
        elif t in _FLOATS:
            for v in (value if fd.is_repeated else (value,)):
                if not math.isfinite(v):
                    raise InvalidValue(f"{path}{fd.name} is {v}")
                if fd.name in _PROB_FIELDS and not 0.0 <= v <= 1.0:
                    raise InvalidValue(f"{path}{fd.name} {v} is outside 0..1")
                if v < 0 and fd.name.endswith("_error"):
                    raise InvalidValue(f"{path}{fd.name} {v} is negative")
    if msg.DESCRIPTOR.name == "Location":
        _check_location(msg, path)


def _check_location(loc, path: str) -> None:
    lim_lat, lim_lon = {_LAT_LNG_DEG: (90.0, 180.0), _LAT_LNG_RAD: (math.pi / 2, math.pi)}.get(
        loc.coordinate_system, (None, None))
    if lim_lat is not None and (abs(loc.y) > lim_lat or abs(loc.x) > lim_lon):
        raise InvalidValue(f"{path}location ({loc.y}, {loc.x}) is not a latitude/longitude")


def check_message(msg) -> None:
    """Raise a typed :class:`MessageError` if ``msg`` (a parsed ``SapientMessage``) breaks the standard."""
    if len(unknown_fields.UnknownFieldSet(msg)):
        raise WrongMessageType("fields a SapientMessage does not have: another message type?")
    if msg.WhichOneof("content") is None and not msg.HasField("node_id"):
        raise WrongMessageType("no content and no node_id: not a SapientMessage")
    _walk(msg, "")
    content = msg.WhichOneof("content")
    if content is not None and len(unknown_fields.UnknownFieldSet(getattr(msg, content))):
        raise WrongMessageType(f"{content} carries fields the schema does not have")
