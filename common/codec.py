"""Encode and decode wire messages: the one place payloads are parsed.

Errors (all subclasses of :class:`WireError`, each with a short ``reason`` used as a
counter label by the services)::

    WireError
    +-- PayloadTooLarge     bytes over the size limit, rejected before parsing
    +-- MalformedPayload    not msgpack, or not a map at the top level
    +-- SchemaVersionError  missing, unknown or future ``schema_version`` (1 and 2 are read)
    +-- WrongKind           a valid message of another kind
    +-- InvalidMessage      missing fields, wrong types, NaN/inf, out-of-range values
"""

from __future__ import annotations

import functools
from typing import TypeVar

import msgpack
import msgspec
import numpy as np
from pydantic import BaseModel, ValidationError

from common.messages import READABLE_SCHEMA_VERSIONS
from common.wire_structs import fast_validators, struct_for

__all__ = [
    "WireError", "PayloadTooLarge", "MalformedPayload", "SchemaVersionError", "WrongKind",
    "InvalidMessage", "encode", "decode", "decode_fast", "fast_decoder", "DEFAULT_MAX_BYTES",
    "pack_appearance", "appearance_vector",
]

DEFAULT_MAX_BYTES = 1 << 20  # detections, tracks, alerts
T = TypeVar("T", bound=BaseModel)


class WireError(ValueError):
    reason = "wire"


class PayloadTooLarge(WireError):
    reason = "too_large"


class MalformedPayload(WireError):
    reason = "malformed"


class SchemaVersionError(WireError):
    reason = "schema_version"


class WrongKind(WireError):
    reason = "wrong_kind"


class InvalidMessage(WireError):
    reason = "invalid"


def encode(msg: BaseModel) -> bytes:
    """Message -> msgpack bytes (a map; bytes fields as msgpack bin)."""
    return msgpack.packb(msg.model_dump(mode="python"), use_bin_type=True)


def decode(payload: bytes | bytearray | memoryview, model: type[T], max_bytes: int = DEFAULT_MAX_BYTES) -> T:
    """Bytes -> a validated ``model`` instance, or a :class:`WireError` subclass."""
    n = len(payload)
    if n > max_bytes:
        raise PayloadTooLarge(f"payload of {n} bytes exceeds the {max_bytes}-byte limit")
    try:
        obj = msgpack.unpackb(bytes(payload), raw=False, use_list=True, strict_map_key=True)
    except Exception as err:  # msgpack raises several unrelated types for bad input
        raise MalformedPayload(f"not msgpack: {type(err).__name__}") from None
    if not isinstance(obj, dict):
        raise MalformedPayload(f"top level is {type(obj).__name__}, expected a map")
    version = obj.get("schema_version")
    if type(version) is not int:
        raise SchemaVersionError("schema_version missing or not an integer")
    if version not in READABLE_SCHEMA_VERSIONS:
        raise SchemaVersionError(f"schema_version {version} not supported (this build reads "
                                 f"{', '.join(map(str, READABLE_SCHEMA_VERSIONS))})")
    want = model.model_fields["kind"].default
    if obj.get("kind") != want:
        raise WrongKind(f"kind {obj.get('kind')!r}, expected {want!r}")
    try:
        return model.model_validate(obj)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise InvalidMessage(f"{err.error_count()} error(s); first at {loc or '(top)'}: {first['msg']}") from None
    except (TypeError, ValueError, OverflowError, RecursionError) as err:
        raise InvalidMessage(f"{type(err).__name__}: {err}") from None


def decode_fast(payload: bytes | bytearray | memoryview, model: type[T], max_bytes: int = DEFAULT_MAX_BYTES):
    """:func:`decode` for the hot paths: the same checks, about three times faster, a read-only view.

    Returns a frozen ``msgspec.Struct`` derived from ``model`` (:mod:`common.wire_structs`):
    the same field names and values as the model, so code reading attributes takes either.
    Anything it refuses is handed to :func:`decode`, so a bad payload raises exactly the
    :class:`WireError` (reason and message) that :func:`decode` gives; where the two ever
    disagreed, :func:`decode`'s verdict (the pydantic model, the contract) stands.
    """
    return fast_decoder(model, max_bytes)(payload)


@functools.cache
def fast_decoder(model: type[BaseModel], max_bytes: int = DEFAULT_MAX_BYTES):
    """:func:`decode_fast` for one model, prepared once: ``payload -> view`` (for per-message loops)."""
    dec = msgspec.msgpack.Decoder(struct_for(model, top_level=True), strict=True).decode
    check = fast_validators(model)
    refused = (msgspec.ValidationError, msgspec.DecodeError, ValueError, TypeError, OverflowError, RecursionError)

    def decode_one(payload):
        n = len(payload)
        if n > max_bytes:
            raise PayloadTooLarge(f"payload of {n} bytes exceeds the {max_bytes}-byte limit")
        try:
            msg = dec(payload)
            if check is not None:
                check(msg)
            return msg
        except refused:
            return decode(payload, model, max_bytes)

    return decode_one


APPEARANCE_SCALE = 127.0  # int8 step of a unit-norm appearance vector's components


def pack_appearance(vec) -> bytes:
    """An appearance vector (components in [-1, 1], e.g. L2-normalised) -> ``appearance_i8`` bytes.

    One signed byte per component, ``round(127 x)``: a 60-vector costs 60 bytes instead of
    540 as msgpack floats, and every byte string is a valid vector (no NaN to check). The
    rounding error is at most 1/254 per component: a cosine distance moves by at most
    D / 254^2 / 2 (4.6e-4 for D = 60; about 1.5e-4 typically), far inside DeepSORT's gate.
    """
    q = np.clip(np.rint(np.asarray(vec, np.float64) * APPEARANCE_SCALE), -127, 127)
    return q.astype(np.int8).tobytes()


def appearance_vector(det) -> np.ndarray | None:
    """A decoded detection's appearance as a float vector (D,), L2-normalised, or None.

    Takes either wire form: ``appearance_i8`` (what the camera agent sends) or
    ``appearance`` (floats).
    """
    if det.appearance_i8 is not None:
        v = np.frombuffer(det.appearance_i8, np.int8).astype(np.float64) / APPEARANCE_SCALE
    elif det.appearance is not None:
        v = np.asarray(det.appearance, np.float64)
    else:
        return None
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v
