"""Deterministic template rewrite of a scene description from grounded facts.

This is the fallback the LLM rewrite is checked against and replaced by when
its output fails validation; it states only what the facts say.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pgg.schemas import Fact

MIN_PROBABILITY = 0.5
"""Facts less certain than this are left out of the text."""
MAX_SPEED_SIGMA_KMH = 1.5
"""A speed less certain than this (1-sigma, km/h) is not stated (a track just begun)."""
MAX_ADDRESSES = 3
"""Addresses stated per window (the nearest unnamed buildings'); farther addressed
buildings are counted with those that have none, so a street of house numbers stays
one sentence. Names are all stated."""


#: OSM ``highway`` values that are no noun of their own in a sentence ("along an
#: asphalt service"), as the phrase OSM's wiki gives them; every other value reads
#: as it is, underscores as spaces ("footway", "steps", "living street").
HIGHWAY_PHRASES = {
    "service": "service road", "residential": "residential street",
    "pedestrian": "pedestrian street", "unclassified": "minor road",
    "primary": "primary road", "secondary": "secondary road", "tertiary": "tertiary road",
    "trunk": "trunk road",
}


def usage_words(usage: str | None) -> str:
    """The English phrase of a path's OSM ``highway`` value ("path" where unknown)."""
    if not usage:
        return "path"
    return HIGHWAY_PHRASES.get(usage, usage.replace("_", " "))


def building_label(fact: Fact) -> str | None:
    """What a description calls a matched building: its name, else its address."""
    return fact.name or fact.address


def building_mentions(facts: Sequence[Fact]) -> tuple[list[str], int]:
    """What a description says of the matched buildings among ``facts``.

    Returns:
        The labels: every name (sorted), then the addresses of the
        :data:`MAX_ADDRESSES` nearest buildings that have no name (by their
        nearest fact's ``distance_m``, unknown last; sorted); and how many other
        matched buildings (distinct OSM ids) there are, those with neither a name
        nor an address and the farther addressed ones, which the text counts.
    """
    matched = [f for f in facts if f.kind == "building" and f.osm_id]
    names = sorted({f.name for f in matched if f.name})
    nearest: dict[str, float] = {}
    for f in matched:
        if not f.name and f.address:
            d = f.distance_m if f.distance_m is not None else math.inf
            nearest[f.address] = min(nearest.get(f.address, math.inf), d)
    stated = set(sorted(nearest, key=lambda a: (nearest[a], a))[:MAX_ADDRESSES])
    others = {f.osm_id for f in matched if not f.name and f.address not in stated}
    return names + sorted(stated), len(others)


def and_list(items: Sequence[str]) -> str:
    """"A", "A and B", "A, B and C"."""
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} and {items[-1]}"


def unnamed_phrase(n: int, *, other: bool) -> str:
    """``n`` >= 1 buildings without a label: "a building", "2 buildings", and after
    labelled ones ("other") "one other building", "2 other buildings"."""
    if n == 1:
        return "one other building" if other else "a building"
    return f"{n} other buildings" if other else f"{n} buildings"


def _building_name(label: str) -> str:
    """A label as the sentence says it: a short capital code reads "Building O"."""
    return f"Building {label}" if label.isupper() and len(label) <= 3 else label


def _path_phrase(fact: Fact) -> str:
    usage = usage_words(fact.usage)
    surface = f"{fact.surface.replace('_', ' ')} " if fact.surface else ""
    name = f" ({fact.name})" if fact.name else ""
    return f"{surface}{usage}{name}"


def template_description(facts: Sequence[Fact], counts: dict[str, int] | None = None) -> str:
    """One or two sentences stating the confident facts.

    Args:
        facts: grounded facts of a window.
        counts: unique tracks per counted class in the window.

    Returns:
        E.g. "A person, Person_01, walks at 5 km/h along a sett pedestrian
        (Städtle) near Rathaus Vaduz, Städtle 32 and 2 other buildings." (buildings
        by name, else by address; those with neither counted).
    """
    sure = [f for f in facts if f.probability is None or f.probability >= MIN_PROBABILITY]
    robot_path = next((f for f in sure if f.kind == "path" and f.track_id == "robot"
                       and f.osm_id), None)
    paths = [f for f in sure if f.kind == "path" and f.osm_id]
    path = robot_path or (paths[0] if paths else None)
    labels, unnamed = building_mentions(sure)
    persons = [f for f in sure if f.kind == "person"]

    def speed(p: Fact) -> str | None:
        if p.speed_kmh is None or (p.speed_sigma_kmh is not None
                                   and p.speed_sigma_kmh > MAX_SPEED_SIGMA_KMH):
            return None
        return f"{p.speed_kmh:.0f} km/h"

    if len(persons) == 1:
        known = speed(persons[0])
        sentence = f"A person, {persons[0].track_id}, walks" + (f" at {known}" if known else "")
    elif persons:
        names = [p.track_id + (f" ({speed(p)})" if speed(p) else "") for p in persons]
        sentence = f"{len(persons)} persons, {', '.join(names[:-1])} and {names[-1]}, walk"
    else:
        sentence = "The robot moves"
    if path is not None:
        phrase = _path_phrase(path)
        sentence += f" along {'an' if phrase[0] in 'aeiou' else 'a'} {phrase}"
    near = [_building_name(n) for n in labels]
    if unnamed:
        near.append(unnamed_phrase(unnamed, other=bool(labels)))
    if near:
        sentence += " near " + and_list(near)
    sentence += "."
    counted = {k: v for k, v in (counts or {}).items() if k != "person" and v > 0}
    if counted:
        sentence += " In view: " + ", ".join(
            f"{v} {k}{'s' if v != 1 else ''}" for k, v in sorted(counted.items())) + "."
    return sentence


def complete_description(baseline: str | None, facts: Sequence[Fact],
                         counts: dict[str, int] | None = None) -> str:
    """The fallback text: the baseline kept verbatim, then every confident fact.

    :func:`template_description` names one path (the robot's); the paths it
    leaves out follow in an extra sentence, so every fact that
    :func:`pgg.augment.facts.fact_sheet` selects is stated by construction.

    Args:
        baseline: the robot's or VLM's own description (None or "" when absent).
        facts: grounded facts of a window.
        counts: unique tracks per counted class in the window.
    """
    sure = [f for f in facts if f.probability is None or f.probability >= MIN_PROBABILITY]
    robot_path = next((f for f in sure if f.kind == "path" and f.track_id == "robot"
                       and f.osm_id), None)
    paths = [f for f in sure if f.kind == "path" and f.osm_id]
    stated = robot_path or (paths[0] if paths else None)
    others: list[str] = []
    seen = {stated.osm_id} if stated is not None else set()
    for f in paths:
        if f.osm_id not in seen:
            seen.add(f.osm_id)
            others.append(_path_phrase(f))
    text = template_description(facts, counts)
    if others:
        text += " Also nearby: " + ", ".join(
            f"{'an' if p[0] in 'aeiou' else 'a'} {p}" for p in others) + "."
    base = (baseline or "").strip()
    if base:
        return f"{base}{'' if base[-1] in '.!?' else '.'} {text}"
    return text
