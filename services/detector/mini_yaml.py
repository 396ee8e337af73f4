"""Dataset yaml files (``data.yaml``): PyYAML's ``safe_load`` when installed, else a small safe subset parser.

The subset is what dataset files use: top-level ``key: value`` lines; values that are scalars
(quoted or plain strings, ints, floats, ``true``/``false``, ``null``/``~``), flow lists
``[a, 'b c']`` and flow maps ``{0: a, 1: b}`` (either may span lines), or an indented block
of ``- item`` lines or of ``key: value`` lines under an empty value; ``#`` comments. Anything
else raises :class:`services.detector.formats.DatasetFormatError` naming the line.
"""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["load_yaml", "parse_yaml_subset"]

_INT = re.compile(r"^[-+]?\d+$")
_FLOAT = re.compile(r"^[-+]?(\d+\.\d*|\.\d+|\d+)([eE][-+]?\d+)?$")


def _error(path, line_no: int, message: str):
    from services.detector.formats import DatasetFormatError  # formats imports this module

    return DatasetFormatError(path, f"line {line_no}", message)


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip()
    return line.rstrip()


def _scalar(text: str):
    t = text.strip()
    if len(t) >= 2 and t[0] == t[-1] and t[0] in "'\"":
        return t[1:-1]
    if t in ("", "~", "null", "Null", "NULL"):
        return None
    if t in ("true", "True", "TRUE"):
        return True
    if t in ("false", "False", "FALSE"):
        return False
    if _INT.match(t):
        return int(t)
    if _FLOAT.match(t):
        return float(t)
    return t


def _split_flow(body: str) -> list[str]:
    parts, quote, cur = [], None, ""
    for ch in body:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == ",":
            parts.append(cur)
            cur = ""
            continue
        cur += ch
    parts.append(cur)
    return [p for p in parts if p.strip()]


def _key_value(text: str):
    """``key: value`` -> (key, value text) or None when the line is not one."""
    m = re.match(r"^(\"[^\"]*\"|'[^']*'|[^:'\"\[\]{}]+?)\s*:(\s+(.*))?$", text.strip())
    if not m:
        return None
    return _scalar(m.group(1)), (m.group(3) or "")


def _value(text: str, path, line_no: int):
    t = text.strip()
    if t.startswith("["):
        if not t.endswith("]"):
            raise _error(path, line_no, "unclosed flow list")
        return [_scalar(p) for p in _split_flow(t[1:-1])]
    if t.startswith("{"):
        if not t.endswith("}"):
            raise _error(path, line_no, "unclosed flow map")
        out = {}
        for p in _split_flow(t[1:-1]):
            kv = _key_value(p)
            if kv is None:
                raise _error(path, line_no, f"not 'key: value' in a flow map: {p.strip()!r}")
            out[kv[0]] = _scalar(kv[1])
        return out
    if t[:1] in ("|", ">", "&", "*", "!"):
        raise _error(path, line_no, "block scalars, anchors and tags need PyYAML")
    return _scalar(t)


def parse_yaml_subset(text: str, path: str | Path = "<yaml>") -> dict:
    """Parse the subset in the module notes into a dict."""
    lines = [(n, _strip_comment(raw)) for n, raw in enumerate(text.splitlines(), 1)]
    lines = [(n, s) for n, s in lines if s.strip() and s.strip() not in ("---", "...")]
    out: dict = {}
    i = 0
    while i < len(lines):
        n, s = lines[i]
        if s[0].isspace():
            raise _error(path, n, f"unexpected indentation: {s.strip()!r}")
        kv = _key_value(s)
        if kv is None:
            raise _error(path, n, f"not 'key: value': {s.strip()!r}")
        key, rest = kv
        i += 1
        if rest.strip()[:1] in ("[", "{"):  # a flow value may span lines until its bracket closes
            close = "]" if rest.strip()[0] == "[" else "}"
            while not rest.strip().endswith(close) and i < len(lines):
                rest += " " + lines[i][1].strip()
                i += 1
            out[key] = _value(rest, path, n)
            continue
        if rest.strip():
            out[key] = _value(rest, path, n)
            continue
        block = []
        while i < len(lines) and lines[i][1][0].isspace():
            block.append(lines[i])
            i += 1
        if not block:
            out[key] = None
        elif all(b.strip().startswith("- ") or b.strip() == "-" for _, b in block):
            out[key] = [_value(b.strip()[1:], path, m) for m, b in block]
        else:
            sub = {}
            for m, b in block:
                kv2 = _key_value(b)
                if kv2 is None or kv2[1].strip() == "":
                    raise _error(path, m, f"nested blocks need PyYAML: {b.strip()!r}")
                sub[kv2[0]] = _value(kv2[1], path, m)
            out[key] = sub
    return out


def load_yaml(path: str | Path):
    """A yaml file's content: PyYAML ``safe_load`` if importable, else :func:`parse_yaml_subset`."""
    p = Path(path)
    text = p.read_text()
    try:
        import yaml
    except ImportError:
        return parse_yaml_subset(text, p)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        raise _error(p, (mark.line + 1) if mark else 0, f"not valid YAML: {err}") from None
