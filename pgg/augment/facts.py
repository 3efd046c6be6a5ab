"""The facts a description must state, in one small record shared by prompt, check and template.

:func:`fact_sheet` applies the same confidence cuts as the template rewriter
(:data:`pgg.augment.template.MIN_PROBABILITY`, ``MAX_SPEED_SIGMA_KMH``), so the
LLM is asked for, and checked against, exactly what the template would state.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from pgg.augment.template import MAX_SPEED_SIGMA_KMH, MIN_PROBABILITY
from pgg.schemas import Fact


@dataclass(frozen=True)
class PathFact:
    """A matched path: OSM ``highway`` usage and ``surface`` (underscores as spaces)."""

    usage: str
    surface: str | None
    name: str | None
    robot_on_it: bool


@dataclass(frozen=True)
class PersonFact:
    """A tracked person: pseudonym and speed in km/h (None when too uncertain to state)."""

    pseudonym: str
    speed_kmh: float | None


@dataclass(frozen=True)
class FactSheet:
    """What a correct description of one window states.

    Attributes:
        buildings: names of matched, named buildings, sorted.
        paths: matched paths, the robot's own first.
        persons: tracked persons in fact order.
        counts: unique tracks per counted class (persons and zeros left out).
    """

    buildings: tuple[str, ...] = ()
    paths: tuple[PathFact, ...] = ()
    persons: tuple[PersonFact, ...] = ()
    counts: Mapping[str, int] = field(default_factory=dict)

    def to_json(self) -> str:
        """The sheet as the JSON the prompt carries (speeds rounded to whole km/h)."""
        data = {
            "buildings": [{"name": b} for b in self.buildings],
            "paths": [{"usage": p.usage, "surface": p.surface, "name": p.name,
                       "robot_on_it": p.robot_on_it} for p in self.paths],
            "persons": [{"pseudonym": p.pseudonym,
                         "speed_kmh": None if p.speed_kmh is None else round(p.speed_kmh)}
                        for p in self.persons],
            "counts": dict(sorted(self.counts.items())),
        }
        return json.dumps(data, ensure_ascii=False, indent=1)


def _words(value: str | None) -> str | None:
    return value.replace("_", " ") if value else None


def fact_sheet(facts: Sequence[Fact], counts: Mapping[str, int] | None = None) -> FactSheet:
    """Select the confident facts of a window (the same cuts as the template)."""
    sure = [f for f in facts if f.probability is None or f.probability >= MIN_PROBABILITY]
    paths: list[PathFact] = []
    seen: set[str] = set()
    for f in sorted((f for f in sure if f.kind == "path" and f.osm_id),
                    key=lambda f: f.track_id != "robot"):
        if f.osm_id in seen:
            continue
        seen.add(f.osm_id or "")
        paths.append(PathFact(usage=_words(f.usage) or "path", surface=_words(f.surface),
                              name=f.name, robot_on_it=f.track_id == "robot"))
    persons = tuple(
        PersonFact(p.track_id, None if p.speed_kmh is None or (
            p.speed_sigma_kmh is not None and p.speed_sigma_kmh > MAX_SPEED_SIGMA_KMH)
            else p.speed_kmh)
        for p in sure if p.kind == "person")
    return FactSheet(
        buildings=tuple(sorted({f.name for f in sure
                                if f.kind == "building" and f.osm_id and f.name})),
        paths=tuple(paths), persons=persons,
        counts={k: v for k, v in (counts or {}).items() if k != "person" and v > 0})
