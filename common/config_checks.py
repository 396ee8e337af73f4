"""Site-file problems in one pass: field errors and whole-site references together.

Pydantic runs a model's own checks only once every field is valid, and stops at the first
one, so a duplicate id or an unknown rooftop used to show only after the field errors were
fixed, one at a time. :func:`reference_problems` checks the references on the raw TOML
mapping instead (every duplicate rooftop or sensor id, every unknown rooftop, the reserved
id, a site without sensors, and each sensor's pose written out: a missing ``yaw_deg``
would silently point it north), whatever else is wrong, and :func:`site_problems` merges them
with the field errors. Paths stay dotted with list indices (``cameras.1.hfov_deg``: the
machine form tests and tools match on); :func:`named_path` writes one for people, naming
list items by their id (``cameras[west-cam2].hfov_deg``).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

__all__ = ["ConfigError", "StrictBase", "named_path", "number_as_text", "pydantic_problems", "reference_problems", "site_problems"]

SENSOR_LISTS = ("cameras", "radars", "plot_radars")
POSE_FIELDS = ("yaw_deg", "pitch_deg")  # required in a site file (roll_deg defaults to 0: level mounts)


_NUMBERS = (float, int, bool)


class ConfigError(ValueError):
    """A site or scenario file that cannot be used (re-exported by :mod:`common.config`).

    Attributes
    ----------
    problems : list of (field_path, reason) pairs, one per error found.
    """

    def __init__(self, source: str, problems: list[tuple[str, str]]):
        self.source = source
        self.problems = problems
        lines = "\n".join(f"  {path}: {reason}" for path, reason in problems)
        super().__init__(f"{source}: {len(problems)} problem(s)\n{lines}")


def number_as_text(annotation: object, value: object) -> str | None:
    """Why ``value`` is refused for a number field (``pitch_deg = "10"``), or None.

    Pydantic's lax mode turns the text ``"10"`` into 10.0 (and ``"yes"`` into True); the site
    format does no coercion, so a number, flag or list of numbers given as text is an error.
    """
    from typing import Union, get_args, get_origin

    args = get_args(annotation)
    if get_origin(annotation) in (Union, type(int | None)):
        kinds = [a for a in args if a is not type(None)]
        annotation = kinds[0] if len(kinds) == 1 else annotation
        args = get_args(annotation)
    if annotation in _NUMBERS and isinstance(value, str):
        return f"a {annotation.__name__}, not the text {value!r} (the site format does no coercion)"
    if get_origin(annotation) is list and args and args[0] in _NUMBERS and isinstance(value, list) \
            and any(isinstance(v, str) for v in value):
        return f"a list of {args[0].__name__}, not text items {value!r} (the site format does no coercion)"
    return None


class StrictBase(BaseModel):
    """Base of every site-file model: unknown fields, NaN/inf and numbers given as text refused."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_text_for_numbers(cls, v, info):
        why = number_as_text(cls.model_fields[info.field_name].annotation, v)
        if why:
            raise ValueError(why)
        return v


def pydantic_problems(err: ValidationError) -> list[tuple[str, str]]:
    """(dotted path, reason) for every error pydantic found."""
    out = []
    for e in err.errors():
        path = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown field (not part of the site format; check the spelling)"
        elif e["type"] == "missing":
            msg = "required field is missing"
        out.append((path, msg))
    return out


def _items(data: dict, name: str) -> list[tuple[int, dict]]:
    v = data.get(name, [])
    return [(i, x) for i, x in enumerate(v) if isinstance(x, dict)] if isinstance(v, list) else []


def reference_problems(data: object) -> list[tuple[str, str]]:
    """Every reference problem of a raw site mapping, each at the path of the item at fault."""
    if not isinstance(data, dict):
        return []
    out: list[tuple[str, str]] = []
    roof_at: dict[str, str] = {}
    for i, r in _items(data, "rooftops"):
        rid = r.get("id")
        if not isinstance(rid, str):
            continue
        if rid in roof_at:
            out.append((f"rooftops.{i}.id", f"duplicate rooftop id {rid!r} (also {roof_at[rid]})"))
        else:
            roof_at[rid] = f"rooftops.{i}.id"
        if rid == "fusion":
            out.append((f"rooftops.{i}.id", "'fusion' is reserved and cannot be a rooftop id"))
    sensor_at: dict[str, str] = {}
    for kind in SENSOR_LISTS:
        for i, s in _items(data, kind):
            sid, roof = s.get("id"), s.get("rooftop")
            if isinstance(sid, str):
                if sid in sensor_at:
                    why = f"duplicate sensor id {sid!r} (also {sensor_at[sid]}; ids are unique across cameras and radars)"
                    out.append((f"{kind}.{i}.id", why))
                else:
                    sensor_at[sid] = f"{kind}.{i}.id"
            for name in POSE_FIELDS:
                if name not in s:
                    why = f"required field is missing (the {kind[:-1]}'s mounting; 0 is north / level: write it out)"
                    out.append((f"{kind}.{i}.{name}", why))
            if isinstance(roof, str) and roof not in roof_at:
                why = f"{kind[:-1]} {sid!r} names unknown rooftop {roof!r} (rooftops: {', '.join(roof_at) or 'none'})"
                out.append((f"{kind}.{i}.rooftop", why))
    if not any(isinstance(data.get(k), list) and data.get(k) for k in SENSOR_LISTS):
        out.append(("(top level)", "a site needs at least one camera or radar"))
    from common.zones_config import zone_reference_problems  # zones_config imports this module

    return out + zone_reference_problems(data)


def site_problems(data: object, err: ValidationError | None) -> list[tuple[str, str]]:
    """Field errors and reference problems of one site mapping, each once.

    ``err`` is pydantic's error for ``data`` (None: the fields validated). The model's own
    reference check reports at most one of them, at the top level; it is replaced by the
    full list.
    """
    refs = reference_problems(data)
    fields = pydantic_problems(err) if err is not None else []
    if refs:
        fields = [p for p in fields if p[0] != "(top level)"]
    return fields + [p for p in refs if p not in fields]


def named_path(data: object, path: str) -> str:
    """``cameras.1.hfov_deg`` -> ``cameras[west-cam2].hfov_deg`` (the item's id, when it has one)."""
    parts = path.split(".")
    out, node = [], data
    for p in parts:
        if isinstance(node, list) and p.isdigit() and int(p) < len(node):
            item = node[int(p)]
            ident = item.get("id") if isinstance(item, dict) else None
            out[-1] += f"[{ident}]" if isinstance(ident, str) and ident else f"[{p}]"
            node = item
            continue
        out.append(p)
        node = node.get(p) if isinstance(node, dict) else None
    return ".".join(out)
