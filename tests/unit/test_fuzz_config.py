"""Site configs with every field wrong in turn: a ConfigError naming that field, nothing else.

Walks every field of the shipped sites, defaults written out (every table, array element
and scalar), and for
each one in turn: gives it a value of the wrong type, deletes it, and adds an unknown field
beside it. ``validate_site`` must raise :class:`ConfigError` whose problems name the field's
path (or, for a deleted optional field, accept the file). Hypothesis then throws arbitrary
values (NaN, inf, huge numbers, strings, nested tables) at random fields: only ConfigError
may come out.
"""

from __future__ import annotations

import copy
import math
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.config import ConfigError, validate_site
from tests.conftest import SITES

SITE_FILES = ("demo.toml", "paper.toml")


def _load(name: str) -> dict:
    """The shipped site with every field written out, defaults included (so each is walked)."""
    return validate_site(tomllib.loads((SITES / name).read_text()), name).model_dump(mode="python")


@pytest.mark.parametrize("name", SITE_FILES)
def test_the_fully_written_out_site_is_valid(name):
    assert validate_site(_load(name)).model_dump(mode="python") == _load(name)


def _leaves(node, prefix=()):
    """Paths of every value under ``node`` (tables and arrays included), depth first."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from _leaves(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield prefix + (i,)
            yield from _leaves(v, prefix + (i,))


def _set(root: dict, path: tuple, value) -> dict:
    out = copy.deepcopy(root)
    node = out
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return out


def _dotted(path: tuple) -> str:
    return ".".join(str(p) for p in path)


def _problems(data: dict) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as ei:
        validate_site(data, "fuzz")
    assert ei.value.problems, "a ConfigError must list its problems"
    return ei.value.problems


def _cases():
    for name in SITE_FILES:
        for path in _leaves(_load(name)):
            yield pytest.param(name, path, id=f"{name}:{_dotted(path)}")


CASES = list(_cases())


def test_the_walk_covers_every_section():
    tops = {(n, p[0]) for n, p in (c.values for c in CASES)}
    for section in ("site", "rooftops", "cameras", "radars", "fusion", "bus"):
        assert ("demo.toml", section) in tops
    assert ("demo.toml", ("fusion", "alerts", "min_confidence")) in [c.values for c in CASES]  # a default
    assert len(CASES) > 300


@pytest.mark.parametrize("name,path", CASES)
def test_a_wrong_type_in_any_field_names_that_field(name, path):
    wrong = {"wrong": "type"}  # a table where a scalar or array belongs, an unknown key where a table does
    problems = _problems(_set(_load(name), path, wrong))
    where = _dotted(path)
    assert any(p == where or p.startswith(where + ".") for p, _ in problems), (where, problems)


@pytest.mark.parametrize("name,path", CASES)
def test_a_deleted_field_is_reported_or_defaulted(name, path):
    data = _load(name)
    node = data
    for p in path[:-1]:
        node = node[p]
    del node[path[-1]]
    try:
        validate_site(data, "fuzz")
    except ConfigError as err:
        assert err.problems
        # a missing required field is named; a shortened array is reported at the array/table
        # that holds it (or the top level for whole-site checks); a deleted rooftop at each
        # sensor that names it (common.config_checks)
        parent = _dotted(path[:-1])
        assert any(p == _dotted(path) or parent.startswith(p) or p.startswith(parent) or p == "(top level)"
                   or (path[0] == "rooftops" and "names unknown rooftop" in r)
                   or (path[0] == "zones" and "names unknown zone" in r)  # an allow entry names it
                   for p, r in err.problems), (path, err.problems)


@pytest.mark.parametrize("name,path", [c for c in CASES if isinstance(c.values[1][-1], str)])
def test_an_unknown_field_beside_any_field_is_named(name, path):
    data = _load(name)
    node = data
    for p in path[:-1]:
        node = node[p]
    if not isinstance(node, dict):
        pytest.skip("inside an array")
    node["surprise_field"] = 1
    problems = _problems(data)
    where = _dotted(path[:-1] + ("surprise_field",))
    assert (where, "unknown field (not part of the site format; check the spelling)") in problems


EVIL = st.one_of(st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.integers(-(10**30), 10**30),
                 st.floats(), st.text(max_size=20), st.booleans(), st.lists(st.floats(), max_size=5),
                 st.just([]), st.just({}), st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
                 st.just("../../etc/passwd"), st.just("tcp/127.0.0.1:7447"), st.just([[1.0, 2.0]] * 65))


@given(st.sampled_from(SITE_FILES), st.data())
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_random_values_anywhere_only_raise_config_error(name, data):
    site = _load(name)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = list(_leaves(site))
        site = _set(site, data.draw(st.sampled_from(paths)), copy.deepcopy(data.draw(EVIL)))
    try:
        validate_site(site, "fuzz")
    except ConfigError as err:
        assert err.problems and all(isinstance(p, str) and isinstance(r, str) for p, r in err.problems)
