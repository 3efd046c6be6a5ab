"""The facts a description must state, in one small record shared by prompt, check and template.

:func:`fact_sheet` applies the same confidence cuts as the template rewriter
(:data:`pgg.augment.template.MIN_PROBABILITY`, ``MAX_SPEED_SIGMA_KMH``), so the
LLM is asked for, and checked against, exactly what the template would state.

Where grounding knows where an object is (:attr:`pgg.schemas.Fact.distance_m`,
``bearing_deg``), the sheet carries a :class:`Place`: the distance in whole
metres and one of eight direction words (:func:`direction_word`), so the model
can attach a fact to the right phrase of the baseline ("the building on the
left"). Stating a place is optional for the model; the check does not require it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from pgg.augment.template import (
    MAX_SPEED_SIGMA_KMH,
    MIN_PROBABILITY,
    building_label,
    building_mentions,
    usage_words,
)
from pgg.schemas import Fact

DIRECTIONS = ("ahead", "ahead-left", "left", "behind-left", "behind", "behind-right", "right",
              "ahead-right")
"""The eight sectors of :func:`direction_word`, counter-clockwise from straight ahead."""
SECTOR_DEG = 360.0 / len(DIRECTIONS)
"""Width of one direction sector (45 degrees), centred on its direction."""


def direction_word(bearing_deg: float | None) -> str | None:
    """The coarse direction of a bearing from the robot's heading.

    Sectors are 45 degrees wide, centred on the eight directions and half-open
    (the lower bound belongs to the sector): ``ahead`` [-22.5, 22.5),
    ``ahead-left`` [22.5, 67.5), ``left`` [67.5, 112.5), ``behind-left``
    [112.5, 157.5), ``behind`` [157.5, 180] and (-180, -157.5), ``behind-right``
    [-157.5, -112.5), ``right`` [-112.5, -67.5), ``ahead-right`` [-67.5, -22.5).

    Args:
        bearing_deg: degrees from the robot's heading, counter-clockwise (left)
            positive; any finite value (wrapped), None when unknown.

    Returns:
        One of :data:`DIRECTIONS`, or None for None or a non-finite bearing.
    """
    if bearing_deg is None or not math.isfinite(bearing_deg):
        return None
    return DIRECTIONS[math.floor((bearing_deg + SECTOR_DEG / 2) / SECTOR_DEG) % len(DIRECTIONS)]


@dataclass(frozen=True)
class Place:
    """Where an object is seen from the robot.

    Attributes:
        distance_m: horizontal distance rounded to whole metres (None when unknown).
        direction: one of :data:`DIRECTIONS` (None when unknown, or when the
            object is under 1 m away: the robot is on it or next to it).
    """

    distance_m: int | None = None
    direction: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The known fields only (an unknown place adds nothing to the prompt)."""
        out: dict[str, Any] = {}
        if self.distance_m is not None:
            out["distance_m"] = self.distance_m
        if self.direction is not None:
            out["direction"] = self.direction
        return out


NOWHERE = Place()


def place_of(facts: Iterable[Fact]) -> Place:
    """The place of the nearest of ``facts`` that has a distance (one object seen
    as several tracks, or one OSM element matched by several)."""
    facts = list(facts)
    known = [f for f in facts if f.distance_m is not None and math.isfinite(f.distance_m)]
    if not known:
        bearings = [f for f in facts if f.bearing_deg is not None]
        return Place(direction=direction_word(bearings[0].bearing_deg)) if bearings else NOWHERE
    nearest = min(known, key=lambda f: f.distance_m or 0.0)
    metres = round(nearest.distance_m or 0.0)
    return Place(distance_m=metres,
                 direction=direction_word(nearest.bearing_deg) if metres >= 1 else None)


@dataclass(frozen=True)
class PathFact:
    """A matched path: its OSM ``highway`` usage as a phrase (:func:`usage_words`) and
    ``surface`` (underscores as spaces)."""

    usage: str
    surface: str | None
    name: str | None
    robot_on_it: bool
    place: Place = NOWHERE


@dataclass(frozen=True)
class PersonFact:
    """A tracked person: pseudonym and speed in km/h (None when too uncertain to state)."""

    pseudonym: str
    speed_kmh: float | None
    place: Place = NOWHERE


@dataclass(frozen=True)
class FactSheet:
    """What a correct description of one window states.

    Attributes:
        buildings: what matched buildings are called: names, then addresses
            (:func:`pgg.augment.template.building_mentions`).
        paths: matched paths, the robot's own first.
        persons: tracked persons in fact order.
        counts: unique tracks per counted class (persons and zeros left out).
        building_places: where each building of ``buildings`` is, by name
            (absent when unknown).
        unnamed_buildings: the other matched buildings (distinct OSM ids: with
            neither a name nor an address, or farther addressed ones), stated as a
            number of buildings.
    """

    buildings: tuple[str, ...] = ()
    paths: tuple[PathFact, ...] = ()
    persons: tuple[PersonFact, ...] = ()
    counts: Mapping[str, int] = field(default_factory=dict)
    building_places: Mapping[str, Place] = field(default_factory=dict)
    unnamed_buildings: int = 0

    def distances_m(self) -> set[int]:
        """Every stated distance (whole metres): numbers a description may use."""
        places = [*self.building_places.values(), *(p.place for p in self.paths),
                  *(p.place for p in self.persons)]
        return {p.distance_m for p in places if p.distance_m is not None}

    def to_json(self, *, places: bool = False, unnamed: bool = False) -> str:
        """The sheet as the JSON the prompt carries (speeds rounded to whole km/h).

        Args:
            places: add ``distance_m`` and ``direction`` to each building, path
                and person whose place is known (prompt versions that explain
                them ask for it; older ones get the JSON they were written for).
            unnamed: add ``unnamed_buildings`` (where not 0), for prompt versions
                that explain it.
        """

        def where(place: Place) -> dict[str, Any]:
            return place.to_json() if places else {}

        data: dict[str, Any] = {
            "buildings": [{"name": b} | where(self.building_places.get(b, NOWHERE))
                          for b in self.buildings],
            "paths": [{"usage": p.usage, "surface": p.surface, "name": p.name,
                       "robot_on_it": p.robot_on_it} | where(p.place) for p in self.paths],
            "persons": [{"pseudonym": p.pseudonym,
                         "speed_kmh": None if p.speed_kmh is None else round(p.speed_kmh)}
                        | where(p.place) for p in self.persons],
            "counts": dict(sorted(self.counts.items())),
        }
        if unnamed and self.unnamed_buildings:
            data["unnamed_buildings"] = self.unnamed_buildings
        return json.dumps(data, ensure_ascii=False, indent=1)


def _words(value: str | None) -> str | None:
    return value.replace("_", " ") if value else None


def fact_sheet(facts: Sequence[Fact], counts: Mapping[str, int] | None = None, *,
               unnamed: bool = True) -> FactSheet:
    """Select the confident facts of a window (the same cuts as the template).

    ``unnamed``: buildings without a name too, by address and as a count (what the
    template states); False: named buildings only, the sheet of prompt versions
    written before (``augment_v1``, ``augment_v2``: :attr:`Prompt.unnamed`).
    """
    sure = [f for f in facts if f.probability is None or f.probability >= MIN_PROBABILITY]
    paths: list[PathFact] = []
    seen: set[str] = set()
    path_facts = [f for f in sure if f.kind == "path" and f.osm_id]
    for f in sorted(path_facts, key=lambda f: f.track_id != "robot"):
        if f.osm_id in seen:
            continue
        seen.add(f.osm_id or "")
        paths.append(PathFact(usage=usage_words(f.usage), surface=_words(f.surface),
                              name=f.name, robot_on_it=f.track_id == "robot",
                              place=place_of(g for g in path_facts if g.osm_id == f.osm_id)))
    persons = tuple(
        PersonFact(p.track_id, None if p.speed_kmh is None or (
            p.speed_sigma_kmh is not None and p.speed_sigma_kmh > MAX_SPEED_SIGMA_KMH)
            else p.speed_kmh, place=place_of([p]))
        for p in sure if p.kind == "person")
    labels, others = building_mentions(sure) if unnamed else (
        sorted({f.name for f in sure if f.kind == "building" and f.osm_id and f.name}), 0)
    labelled = [f for f in sure if f.kind == "building" and f.osm_id
                and building_label(f) in labels]
    places = {b: place_of(f for f in labelled if building_label(f) == b) for b in labels}
    return FactSheet(
        buildings=tuple(labels), paths=tuple(paths), persons=persons,
        counts={k: v for k, v in (counts or {}).items() if k != "person" and v > 0},
        building_places={b: p for b, p in places.items() if p != NOWHERE},
        unnamed_buildings=others)
