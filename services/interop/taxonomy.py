"""Classes across taxonomies: uavfuse's four classes <-> SAPIENT class names (pure; no I/O).

SAPIENT (BSI Flex 335 v2.0) has no fixed class list: each node declares the classes it
reports, as a tree (``ClassDefinition`` with levelled ``SubClass`` entries), in its
Registration, and reports ``DetectionReportClassification`` entries (``type``, confidence,
``sub_class`` levels) from that tree.

**Out** (what ``uavfuse sapient out`` declares and reports; :data:`OUR_TREE`):

=============  ===================  ======================
uavfuse class  SAPIENT class        sub-class (level 1)
=============  ===================  ======================
quadrotor      ``UAV``              ``Multirotor``
helicopter     ``Manned Aircraft``  ``Rotary Wing``
airplane       ``Manned Aircraft``  ``Fixed Wing``
bird           ``Bird``             --
unknown        ``Unknown``          --
=============  ===================  ======================

Every report carries all scored classes with their fused scores (multi-class confidence),
the label first.

**In** (third-party nodes' names, :func:`our_class`): a class name and its sub-classes are
matched case-insensitively, most specific level first, by keyword: ``multirotor``,
``quadcopter``, ``quadrotor``, ``hexacopter``, ``octocopter``, ``drone``, ``uav``, ``uas``,
``rpas`` -> quadrotor (our class for small unmanned aircraft: a fixed-wing *UAV* is scored
as quadrotor too, it is what a counter-UAS site alerts on); ``helicopter``, ``rotary wing``,
``rotorcraft`` -> helicopter; ``fixed wing``, ``aeroplane``, ``airplane``, ``aircraft``,
``jet``, ``plane`` -> airplane (unless under a UAV class); ``bird``, ``avian`` -> bird.
Anything else (``Human``, ``Vehicle``, ``Unknown``, ``Clutter``) maps to no class: the
detection is still fused for its position, with no class evidence (an absent class is not
scored, common/README.md). A class's confidence becomes that class's score; two entries
mapping to one class keep the higher. A classification with no confidence scores 0.5.
"""

from __future__ import annotations

import re

__all__ = ["OUR_TREE", "our_class", "our_scores", "sapient_class_of"]

# uavfuse label -> (SAPIENT class, level-1 sub-class or None)
OUR_TREE: dict[str, tuple[str, str | None]] = {
    "quadrotor": ("UAV", "Multirotor"),
    "helicopter": ("Manned Aircraft", "Rotary Wing"),
    "airplane": ("Manned Aircraft", "Fixed Wing"),
    "bird": ("Bird", None),
    "unknown": ("Unknown", None),
}

_UAV = re.compile(r"multi-?rotor|quad-?copter|quad-?rotor|hexa-?copter|octo-?copter|drone|\buav|\buas|rpas")
_HELI = re.compile(r"helicopter|rotary[ -]?wing|rotorcraft")
_PLANE = re.compile(r"fixed[ -]?wing|aeroplane|airplane|aircraft|\bjet\b|\bplane\b")
_BIRD = re.compile(r"bird|avian")


def sapient_class_of(label: str) -> tuple[str, str | None]:
    """(SAPIENT class, sub-class) for a uavfuse label."""
    return OUR_TREE.get(label, OUR_TREE["unknown"])


def _one(name: str) -> str | None:
    n = name.lower()
    if _UAV.search(n):
        return "quadrotor"
    if _HELI.search(n):
        return "helicopter"
    if _BIRD.search(n):
        return "bird"
    if _PLANE.search(n):
        return "airplane"
    return None


def our_class(path: list[str]) -> str | None:
    """Our class for a SAPIENT class path ``[class, sub-class level 1, level 2, ...]``, or None.

    The most specific level that maps wins, except that anything under a UAV class stays
    quadrotor (a "UAV / Fixed Wing" is a small unmanned aircraft, not an airplane).
    """
    mapped = [_one(p) for p in path]
    if "quadrotor" in mapped:
        return "quadrotor"
    for m in reversed(mapped):
        if m is not None:
            return m
    return None


def our_scores(classifications) -> dict[str, float]:
    """``DetectionReportClassification`` entries -> our class scores (absent: not scored)."""
    out: dict[str, float] = {}
    for c in classifications:
        path, subs = [c.type], list(c.sub_class)
        while subs:  # follow the first sub-class chain (the reported most likely one)
            path.append(subs[0].type)
            subs = list(subs[0].sub_class)
        cls = our_class(path)
        if cls is None:
            continue
        conf = c.confidence if c.HasField("confidence") else 0.5
        out[cls] = max(out.get(cls, 0.0), float(min(max(conf, 0.0), 1.0)))
    return out
