"""One pyosmium pass over an OSM file: the raw elements a map is built from.

:func:`read_osm` reads relations first (to learn which ways are members of the
relations pgg reads), then nodes and ways with node locations cached by osmium,
into a :class:`Pending` of tags, lon/lat coordinates and relation members, which
:mod:`pgg.osm.load` assembles into geometry. Relations read: ``type=multipolygon``
buildings; path areas (a usable ``highway``, such as a pedestrian plaza; a
multipolygon is an area by itself, where a closed way needs ``area=yes``) when
asked for, else counted as skipped; and ``type=building`` relations, whose
``outline`` way is the footprint (with the relation's tags) unless that way is
tagged a building itself and so is one already; their ``part`` members add
nothing. A way or relation written more than once is read once (the first copy).

The checks on the raw file live here too: coordinates that are no WGS84 degrees
and the size a gzip/bz2 OSM XML file inflates to.
"""

from __future__ import annotations

import bz2
import gzip
import math
import re
import zlib
from array import array
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import osmium

from pgg.errors import InvalidInput
from pgg.osm.features import FeatureKind, decode_key, osm_key
from pgg.osm.map import STAT_KEYS

#: highway values that are not (yet / any more) usable ways.
SKIP_HIGHWAYS = frozenset({"proposed", "abandoned", "razed", "dismantled", "disused", "no"})
#: osmium's coordinate of a location it does not know (a node missing from the file).
_UNDEFINED_COORDINATE = 2**31 - 1
#: a ``lat``/``lon`` attribute written with an exponent (``"4.71e1"``, ``"1e400"``).
_EXPONENT_COORDINATE = re.compile(rb"""\b(lat|lon)\s*=\s*["']([^"'<>]*[eE][^"'<>]*)["']""")
#: bytes of OSM XML read at a time by the checks that scan a whole file.
_SCAN_CHUNK = 16 * 1024 * 1024
#: what reading a corrupt gzip / bz2 stream raises.
STREAM_ERRORS = (OSError, EOFError, ValueError, zlib.error)


@dataclass
class Pending:
    """Features collected in lon/lat before projection."""

    stats: dict[str, int] = field(default_factory=lambda: {k: 0 for k in STAT_KEYS})
    lon: array[float] = field(default_factory=lambda: array("d"))
    lat: array[float] = field(default_factory=lambda: array("d"))
    # (kind, key, tags, start, end, as_area) for ways; coords lon[start:end]
    ways: list[tuple[FeatureKind, int, dict[str, str], int, int, bool]] = field(
        default_factory=list)
    spans: dict[int, tuple[int, int] | None] = field(default_factory=dict)
    # (kind, key, tags, [(way_id, role)], outline): outline for a type=building relation
    relations: list[tuple[FeatureKind, int, dict[str, str], list[tuple[int, str]], bool]] = \
        field(default_factory=list)
    # member ways that are buildings themselves (a type=building relation's outline)
    member_buildings: set[int] = field(default_factory=set)

    def bump(self, name: str) -> None:
        self.stats[name] = self.stats.get(name, 0) + 1


_Tags = Mapping[str, str] | osmium.osm.TagList


def is_building(tags: _Tags) -> bool:
    """Whether an element's tags make it a building (``building`` other than ``no``)."""
    return tags.get("building", "no") != "no"


def is_path(tags: _Tags) -> bool:
    """Whether an element's tags make it a path (a ``highway`` not in :data:`SKIP_HIGHWAYS`)."""
    return "highway" in tags and tags["highway"] not in SKIP_HIGHWAYS


def _relation_kind(tags: Mapping[str, str]) -> FeatureKind | None:
    """What a relation is on the map: a building (``type=multipolygon`` with a
    ``building`` tag, or ``type=building``), a path area (``type=multipolygon`` with a
    usable ``highway``, such as a pedestrian plaza), or nothing pgg reads (None)."""
    rtype = tags.get("type")
    if rtype == "building" or (rtype == "multipolygon" and is_building(tags)):
        return "building"
    if rtype == "multipolygon" and is_path(tags):
        return "path"
    return None


def _read_relations(path: Path, pending: Pending, path_areas: bool) -> set[int]:
    """The building (and with ``path_areas`` the path-area) relations into ``pending``;
    returns their member ways."""
    members: set[int] = set()
    seen: set[int] = set()
    unresolved: list[set[int]] = []  # outline relations of type=building relations
    for rel in osmium.FileProcessor(str(path), osmium.osm.RELATION):
        if not isinstance(rel, osmium.osm.Relation):
            continue
        tags = dict(rel.tags)
        kind = _relation_kind(tags)
        if kind is None:
            continue
        if rel.id in seen:
            pending.bump("skipped_duplicate")
            continue
        seen.add(rel.id)
        if kind == "path" and not path_areas:
            pending.bump("skipped_path_area_relation")
            continue
        outline = tags["type"] == "building"
        if outline:  # the building's geometry is its outline member; parts add nothing
            ways = [(m.ref, "outer") for m in rel.members if m.type == "w" and m.role == "outline"]
            if not ways:
                unresolved.append({m.ref for m in rel.members
                                   if m.type == "r" and m.role == "outline"})
                continue
        else:
            ways = [(m.ref, m.role) for m in rel.members if m.type == "w"]
        if not ways:
            pending.bump("skipped_empty_relation")
            continue
        members.update(w for w, _ in ways)
        pending.relations.append((kind, osm_key("relation", rel.id), tags, ways, outline))
    buildings = {decode_key(key)[1] for kind, key, *_ in pending.relations if kind == "building"}
    # an outline that is a building multipolygon is a building itself; any other is skipped
    pending.stats["skipped_empty_relation"] += sum(1 for refs in unresolved
                                                   if not refs & buildings)
    return members


def read_osm(path: Path, path_areas: bool) -> Pending:
    pending = Pending()
    members = _read_relations(path, pending, path_areas)
    seen: set[int] = set()  # ids of the ways read, to skip repeated copies
    processor = (osmium.FileProcessor(str(path), osmium.osm.NODE | osmium.osm.WAY)
                 .with_locations()
                 .with_filter(osmium.filter.EntityFilter(osmium.osm.WAY)))
    lon, lat = pending.lon, pending.lat
    for way in processor:
        if not isinstance(way, osmium.osm.Way):
            continue
        wtags = way.tags
        building = "building" in wtags and is_building(wtags)
        path_way = not building and "highway" in wtags and is_path(wtags)
        if not (building or path_way or way.id in members):
            continue
        if way.id in seen:
            pending.bump("skipped_duplicate")
            continue
        seen.add(way.id)
        start = len(lon)
        complete = True
        for nd in way.nodes:
            loc = nd.location
            if not loc.valid():
                if loc.x != _UNDEFINED_COORDINATE or loc.y != _UNDEFINED_COORDINATE:
                    raise InvalidInput("map", f"node {nd.ref} (of way {way.id}) lies outside "
                                       f"WGS84: lat {loc.y / 1e7}, lon {loc.x / 1e7} (|lat| "
                                       "<= 90, |lon| <= 180)")
                complete = False
                break
            lon.append(loc.lon)
            lat.append(loc.lat)
        if not complete:
            del lon[start:], lat[start:]
        if way.id in members:
            pending.spans[way.id] = (start, len(lon)) if complete else None
            if building:
                pending.member_buildings.add(way.id)
        if not (building or path_way):
            continue
        if not complete:
            pending.bump("skipped_missing_nodes")
            continue
        tags = dict(wtags)
        closed = len(way.nodes) >= 2 and way.nodes[0].ref == way.nodes[-1].ref
        if building and not closed:
            pending.bump("skipped_unclosed")
            continue
        as_area = building or (closed and tags.get("area") == "yes")
        pending.ways.append(("building" if building else "path", osm_key("way", way.id), tags,
                             start, len(lon), as_area))
    return pending


def _open_xml(path: Path) -> Any:
    name = path.name.lower()
    if name.endswith(".gz"):
        return gzip.open(path, "rb")
    if name.endswith(".bz2"):
        return bz2.open(path, "rb")
    return path.open("rb")


def check_exponent_coordinates(path: Path) -> None:
    """Reject OSM XML whose ``lat``/``lon`` written with an exponent is no WGS84 degree.

    libosmium parses such a coordinate itself, and one whose exponent overflows its
    integer arithmetic (``lat="1e400"``) comes out as 0 instead of an error, a node on
    the equator. Only called when a node the map uses lies at exactly 0.

    Raises:
        InvalidInput: ``map``, naming the coordinate.
    """
    tail = b""
    with _open_xml(path) as f:
        while chunk := f.read(_SCAN_CHUNK):
            text = tail + chunk
            for m in _EXPONENT_COORDINATE.finditer(text):
                axis, raw = m.group(1).decode(), m.group(2).decode("ascii", "replace")
                limit = 90.0 if axis == "lat" else 180.0
                try:
                    value = float(raw)
                except ValueError:
                    value = math.nan
                if not (math.isfinite(value) and abs(value) <= limit):
                    raise InvalidInput("map", f"coordinate {axis}={raw!r} is not a WGS84 "
                                       f"degree value (|{axis}| <= {limit:g})")
            tail = text[-256:]


def check_inflated_size(path: Path, limit_bytes: int) -> None:
    """Refuse a gzip / bz2 OSM XML file that inflates to more than ``limit_bytes``.

    Inflates the file once, keeping nothing (memory: one chunk); other files pass.

    Raises:
        InvalidInput: ``map``, naming the limit's setting.
        OSError, EOFError, zlib.error: a corrupt stream (:data:`STREAM_ERRORS`).
    """
    if not path.name.lower().endswith((".gz", ".bz2")):
        return
    total = 0
    with _open_xml(path) as f:
        while chunk := f.read(_SCAN_CHUNK):
            total += len(chunk)
            if total > limit_bytes:
                raise InvalidInput("map", f"{path.name} inflates to more than {limit_bytes} "
                                   "bytes of OSM XML (the limit "
                                   "PGG_MAX_MAP_DECOMPRESSED_BYTES)")
