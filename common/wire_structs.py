"""Fast decoding views of the wire messages: msgspec Structs derived from the pydantic models.

The pydantic models in :mod:`common.messages` stay the one source of truth for the wire
contract. :func:`struct_for` *derives* (at first use, never by hand) a frozen
``msgspec.Struct`` with the same fields, types, defaults and constraints, and
:func:`fast_validators` collects the models' own ``after`` validators (the very functions
pydantic runs), so a message decoded here is checked by the same rules:

* ``extra="forbid"`` -> ``forbid_unknown_fields``; ``strict`` -> msgspec's strict decoding
  (no str -> number, no float -> int, no bool -> number);
* ``ge/gt/le/lt``, ``min_length/max_length`` and ``pattern`` -> ``msgspec.Meta``;
  integer ``lt``/``gt`` become ``le``/``ge`` one step inside; a pattern's final ``$`` (end of
  text in pydantic's Rust regex) becomes ``\\Z`` (Python's ``$`` also matches before a
  trailing newline);
* ``allow_inf_nan=False`` -> every float gets finite bounds (NaN fails every bound);
* a top-level message's ``schema_version`` and ``kind`` are required (``codec.decode``
  requires them too, although the models give them defaults).

Anything the derivation does not know (another validator mode, an alias, a type it does
not map) raises ``NotImplementedError`` when the struct is first built, not a silently
weaker check; ``tests/unit/test_wire_structs.py`` checks, field by field and on hostile
payloads, that both decoders accept and reject the same messages.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import sys
import types
import typing
from collections.abc import Callable
from typing import Annotated, Any, Literal, Union

import msgspec
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

__all__ = ["constraints_of", "fast_validators", "struct_for"]

FLOAT_MAX = sys.float_info.max
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
_KNOWN = ("ge", "gt", "le", "lt", "min_length", "max_length", "pattern")
TOP_LEVEL_REQUIRED = ("schema_version", "kind")


def constraints_of(metadata) -> dict[str, Any]:
    """Constraint name -> value from pydantic/annotated-types metadata objects.

    Raises ``NotImplementedError`` on a constraint this module does not translate.
    """
    out: dict[str, Any] = {}
    for m in metadata:
        if isinstance(m, FieldInfo):
            out.update(constraints_of(m.metadata))
            continue
        items = (vars(m) if not dataclasses.is_dataclass(m) else
                 {f.name: getattr(m, f.name) for f in dataclasses.fields(m)})
        for k, v in items.items():
            if v is None:
                continue
            if k not in _KNOWN:
                raise NotImplementedError(f"constraint {k}={v!r} ({type(m).__name__}) has no msgspec translation")
            out[k] = v
    return out


def _meta(base, c: dict[str, Any]):
    """``base`` annotated with the msgspec form of constraints ``c``."""
    c = dict(c)
    if base is float:  # allow_inf_nan=False: finite bounds on both sides
        if "ge" not in c and "gt" not in c:
            c["ge"] = -FLOAT_MAX
        if "le" not in c and "lt" not in c:
            c["le"] = FLOAT_MAX
    elif base is int:
        if "lt" in c:
            c["le"] = min(c.get("le", INT64_MAX), c.pop("lt") - 1)
        if "gt" in c:
            c["ge"] = max(c.get("ge", INT64_MIN), c.pop("gt") + 1)
        for k in ("ge", "le"):
            if k in c and not INT64_MIN <= c[k] <= INT64_MAX:
                raise NotImplementedError(f"integer bound {k}={c[k]} outside int64")
    if "pattern" in c:
        p = c["pattern"]
        if p.endswith("$") and not p.endswith("\\$"):
            p = p[:-1] + "\\Z"
        c["pattern"] = p
    return Annotated[base, msgspec.Meta(**c)] if c else base


def _map(tp, constraints: dict[str, Any] | None = None):
    """A pydantic field annotation -> the msgspec annotation with the same meaning."""
    c = constraints or {}
    origin = typing.get_origin(tp)
    if origin is Annotated:
        base, *meta = typing.get_args(tp)
        return _map(base, {**constraints_of(meta), **c})
    if tp in (int, float, str):
        return _meta(tp, c)
    if tp in (bool, bytes, type(None)):
        return _meta(tp, c) if tp is bytes else tp
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        if c:
            raise NotImplementedError(f"constraints on a nested model {tp.__name__}")
        return struct_for(tp)
    if origin is Literal:
        return tp
    if origin is list:
        (item,) = typing.get_args(tp)
        return _meta(list[_map(item)], c)
    if origin is dict:
        k, v = typing.get_args(tp)
        return _meta(dict[_map(k), _map(v)], c)
    if origin in (Union, types.UnionType):
        if c:
            raise NotImplementedError("constraints on a union")
        return Union[tuple(_map(a) for a in typing.get_args(tp))]  # noqa: UP007 -- built at run time
    raise NotImplementedError(f"no msgspec mapping for {tp!r}")


def _default(value):
    """A field default as msgspec wants it (a factory for anything mutable)."""
    if isinstance(value, BaseModel):
        cls, raw = struct_for(type(value)), value.model_dump(mode="python")
        return msgspec.field(default_factory=lambda: msgspec.convert(raw, cls, strict=True))
    if isinstance(value, (list, dict)):
        return msgspec.field(default_factory=functools.partial(type(value), value))
    return value


@functools.cache
def struct_for(model: type[BaseModel], top_level: bool = False) -> type[msgspec.Struct]:
    """The msgspec Struct derived from ``model`` (cached; same field names, types, constraints).

    ``top_level``: the message as :func:`common.codec.decode` takes it, with
    ``schema_version`` and ``kind`` required.
    """
    cfg = model.model_config
    if cfg.get("extra") != "forbid" or not cfg.get("strict") or cfg.get("allow_inf_nan") is not False:
        raise NotImplementedError(f"{model.__name__}: only strict, extra='forbid', no-NaN models are derived")
    fields = []
    for name, f in model.model_fields.items():
        if f.alias not in (None, name) or f.validation_alias not in (None, name):
            raise NotImplementedError(f"{model.__name__}.{name}: aliases are not derived")
        tp = _map(f.annotation, constraints_of(f.metadata))
        required = f.is_required() or (top_level and name in TOP_LEVEL_REQUIRED)
        if required:
            fields.append((name, tp))
        elif f.default_factory is not None:
            fields.append((name, tp, msgspec.field(default_factory=f.default_factory)))
        else:
            fields.append((name, tp, _default(f.default if f.default is not PydanticUndefined else None)))
    suffix = "Wire" if top_level else "View"
    return msgspec.defstruct(f"{model.__name__}{suffix}", fields, kw_only=True, frozen=True,
                             forbid_unknown_fields=True, module=__name__)


def _nested_models(tp) -> list[tuple[type[BaseModel], str]]:
    """Models reachable in one field annotation, with how they sit: 'one', 'list' or 'dict'."""
    origin = typing.get_origin(tp)
    if origin is Annotated:
        return _nested_models(typing.get_args(tp)[0])
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [(tp, "one")]
    if origin is list:
        return [(m, "list") for m, how in _nested_models(typing.get_args(tp)[0]) if how == "one"]
    if origin is dict:
        return [(m, "dict") for m, how in _nested_models(typing.get_args(tp)[1]) if how == "one"]
    if origin in (Union, types.UnionType):
        return [x for a in typing.get_args(tp) for x in _nested_models(a)]
    return []


@functools.cache
def fast_validators(model: type[BaseModel]) -> Callable[[Any], None] | None:
    """One function running ``model``'s own validators (nested models' first) on a decoded struct.

    None when the model and everything inside it has none. Only ``after`` validators are
    supported (they see the decoded value, as here); a validator raises ``ValueError``.
    """
    dec = model.__pydantic_decorators__
    if dec.validators or dec.root_validators:
        raise NotImplementedError(f"{model.__name__}: v1-style validators are not derived")
    for d in [*dec.field_validators.values(), *dec.model_validators.values()]:
        if d.info.mode != "after":
            raise NotImplementedError(f"{model.__name__}.{d.cls_var_name}: mode {d.info.mode!r} is not derived")
    for d in dec.field_validators.values():
        if len(inspect.signature(d.func).parameters) != 1:
            raise NotImplementedError(f"{model.__name__}.{d.cls_var_name}: a validator taking more than the value")
    field_checks = [(fname, d.func) for d in dec.field_validators.values() for fname in d.info.fields]
    model_checks = [d.func for d in dec.model_validators.values()]
    nested = []
    for name, f in model.model_fields.items():
        for sub, how in _nested_models(f.annotation):
            check = fast_validators(sub)
            if check is not None:
                nested.append((name, how, check))
    if not (field_checks or model_checks or nested):
        return None

    steps = [*(_nested_step(name, how, check) for name, how, check in nested),
             *([_fields_step(field_checks)] if field_checks else []), *model_checks]
    if len(steps) == 1:
        return steps[0]

    def run(obj) -> None:
        for step in steps:
            step(obj)

    return run


def _nested_step(name: str, how: str, check: Callable[[Any], None]) -> Callable[[Any], None]:
    """Run ``check`` on the model(s) held in field ``name`` (one, a list's items or a dict's values)."""
    if how == "one":
        def step(obj) -> None:
            v = getattr(obj, name)
            if v is not None:
                check(v)
    else:
        def step(obj) -> None:
            v = getattr(obj, name)
            if v:
                for item in (v if how == "list" else v.values()):
                    if item is not None:
                        check(item)
    return step


def _fields_step(checks: list[tuple[str, Callable[[Any], Any]]]) -> Callable[[Any], None]:
    """Run field validators ``(field name, validator)``, keeping what each returns (as pydantic does)."""
    def step(obj) -> None:
        for name, func in checks:
            v = getattr(obj, name)
            out = func(v)
            if out is not v:
                msgspec.structs.force_setattr(obj, name, out)
    return step
