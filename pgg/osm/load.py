"""Read OSM XML / PBF (pyosmium) and GeoJSON files into an :class:`OsmMap`.

OSM files are read in two passes: relations first (to learn which ways are
members of the relations pgg reads), then nodes and ways with node locations
cached by osmium. Relations read: ``type=multipolygon`` buildings; path areas
(a usable ``highway``, such as a pedestrian plaza; a multipolygon is an area by
itself, where a closed way needs ``area=yes``) when asked for, else counted as
skipped (:func:`load_map`); and ``type=building`` relations,
whose ``outline`` way is the footprint (with the relation's tags) unless that way
is tagged a building itself and so is one already; their ``part`` members add
nothing. A way or relation written more than once is read once (the first copy).
Ways and multipolygons are assembled here rather than by osmium's area handler,
so that every repair or skip is counted in :attr:`OsmMap.stats` instead of being
dropped silently. All node coordinates are projected to the map's ENU frame
once, in one vectorized call.
"""

from __future__ import annotations

import bz2
import gzip
import json
import math
import re
from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import osmium
import shapely

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame
from pgg.osm.bbox import BBox, bbox_centre, bbox_polygon_enu, lon_centre, validate_bbox
from pgg.osm.features import FeatureKind, FeatureSet, decode_key, id_to_key, osm_key
from pgg.osm.map import STAT_KEYS, OsmMap

OSM_SUFFIXES = (".osm.pbf", ".pbf", ".osm", ".osm.gz", ".osm.bz2")
GEOJSON_SUFFIXES = (".geojson", ".json")
#: highway values that are not (yet / any more) usable ways.
SKIP_HIGHWAYS = frozenset({"proposed", "abandoned", "razed", "dismantled", "disused", "no"})
#: polygons below this area (m^2) count as degenerate.
MIN_AREA_M2 = 1e-3
#: osmium's coordinate of a location it does not know (a node missing from the file).
_UNDEFINED_COORDINATE = 2**31 - 1
#: a ``lat``/``lon`` attribute written with an exponent (``"4.71e1"``, ``"1e400"``).
_EXPONENT_COORDINATE = re.compile(rb"""\b(lat|lon)\s*=\s*["']([^"'<>]*[eE][^"'<>]*)["']""")
#: bytes of OSM XML scanned at a time by :func:`_check_exponent_coordinates`.
_SCAN_CHUNK = 16 * 1024 * 1024

Origin = EnuFrame | tuple[float, float] | None

#: the package's bundled default map: Vaduz centre (© OpenStreetMap contributors, ODbL 1.0).
BUNDLED_MAP = Path(__file__).resolve().parents[1] / "data" / "vaduz_centre.osm.gz"


@dataclass
class _Pending:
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


def _is_building(tags: _Tags) -> bool:
    return tags.get("building", "no") != "no"


def _is_path(tags: _Tags) -> bool:
    return "highway" in tags and tags["highway"] not in SKIP_HIGHWAYS


def _relation_kind(tags: Mapping[str, str]) -> FeatureKind | None:
    """What a relation is on the map: a building (``type=multipolygon`` with a
    ``building`` tag, or ``type=building``), a path area (``type=multipolygon`` with a
    usable ``highway``, such as a pedestrian plaza), or nothing pgg reads (None)."""
    rtype = tags.get("type")
    if rtype == "building" or (rtype == "multipolygon" and _is_building(tags)):
        return "building"
    if rtype == "multipolygon" and _is_path(tags):
        return "path"
    return None


def _read_relations(path: Path, pending: _Pending, path_areas: bool) -> set[int]:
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


def _read_osm(path: Path, path_areas: bool) -> _Pending:
    pending = _Pending()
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
        building = "building" in wtags and _is_building(wtags)
        path_way = not building and "highway" in wtags and _is_path(wtags)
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


def _polygonal(geom: Any) -> Any:
    """The polygonal part of a (repaired) geometry, or None."""
    parts = [p for p in shapely.get_parts(geom) if shapely.get_type_id(p) in (3, 6)]
    if not parts:
        return None
    return shapely.union_all(parts) if len(parts) > 1 else parts[0]


def _repair(geom: Any, stats: dict[str, int]) -> Any:
    """Valid polygonal geometry or None (counted as degenerate)."""
    if not shapely.is_valid(geom):
        geom = _polygonal(shapely.make_valid(geom))
        if geom is None or shapely.area(geom) < MIN_AREA_M2:
            stats["skipped_degenerate"] += 1
            return None
        stats["repaired_self_intersection"] += 1
    elif shapely.area(geom) < MIN_AREA_M2:
        stats["skipped_degenerate"] += 1
        return None
    return geom


def _assemble(pending: _Pending, xy: np.ndarray, stats: dict[str, int],
              ) -> dict[FeatureKind, tuple[list[int], list[Any], list[dict[str, str]]]]:
    out: dict[FeatureKind, tuple[list[int], list[Any], list[dict[str, str]]]] = {
        "building": ([], [], []), "path": ([], [], [])}
    for kind, key, tags, start, end, as_area in pending.ways:
        coords = xy[start:end]
        if as_area:
            if end - start < 4:
                stats["skipped_degenerate"] += 1
                continue
            geom = _repair(shapely.Polygon(coords), stats)
        elif end - start < 2 or not np.any(coords != coords[0]):
            stats["skipped_degenerate"] += 1
            continue
        else:
            geom = shapely.LineString(coords)
        if geom is not None:
            out[kind][0].append(key)
            out[kind][1].append(geom)
            out[kind][2].append(tags)
    for kind, key, tags, members, outline in pending.relations:
        if outline and any(w in pending.member_buildings for w, _ in members):
            continue  # a type=building relation whose outline way is the building already
        spans = [(pending.spans.get(w), role) for w, role in members]
        if any(span is None for span, _ in spans):
            stats["skipped_missing_members"] += 1
            continue
        lines: dict[str, list[Any]] = {"outer": [], "inner": []}
        for span, role in spans:
            assert span is not None
            if span[1] - span[0] >= 2:
                lines["inner" if role == "inner" else "outer"].append(
                    shapely.LineString(xy[span[0]:span[1]]))
        if not lines["outer"]:
            stats["skipped_empty_relation"] += 1
            continue
        outer = _polygonal(shapely.polygonize(lines["outer"]))
        if outer is None:
            stats["skipped_unclosed"] += 1
            continue
        inner = _polygonal(shapely.polygonize(lines["inner"])) if lines["inner"] else None
        geom = _repair(outer if inner is None else shapely.difference(outer, inner), stats)
        if geom is not None:
            out[kind][0].append(key)
            out[kind][1].append(geom)
            out[kind][2].append(tags)
    return out


def _frame_for(origin: Origin, bbox: BBox | None, lon: np.ndarray, lat: np.ndarray,
               ) -> EnuFrame:
    if isinstance(origin, EnuFrame):
        return origin
    if origin is not None:
        return EnuFrame(float(origin[0]), float(origin[1]))
    if bbox is not None:
        return EnuFrame(*bbox_centre(bbox))
    if len(lon) == 0:
        raise InvalidInput("map", "contains no buildings or paths")
    # the shortest arc of the longitudes: a map across the antimeridian centres on 180
    return EnuFrame((float(lat.min()) + float(lat.max())) / 2.0, lon_centre(lon))


def _finish(frame: EnuFrame, found: Mapping[FeatureKind, tuple[list[int], list[Any],
                                                                 list[dict[str, str]]]],
            stats: dict[str, int], bbox: BBox | None, source: Path) -> OsmMap:
    sets = {kind: FeatureSet.from_tags(kind, *found[kind]) for kind in ("building", "path")}
    if bbox is not None:
        box = bbox_polygon_enu(frame, bbox)
        sets = {k: s.subset(shapely.intersects(s.geoms, box)) for k, s in sets.items()}
    if len(sets["building"]) == 0 and len(sets["path"]) == 0:
        raise InvalidInput("map", "contains no buildings or paths")
    return OsmMap(frame=frame, buildings=sets["building"], paths=sets["path"], stats=stats,
                  source=source)


def _open_xml(path: Path) -> Any:
    name = path.name.lower()
    if name.endswith(".gz"):
        return gzip.open(path, "rb")
    if name.endswith(".bz2"):
        return bz2.open(path, "rb")
    return path.open("rb")


def _check_exponent_coordinates(path: Path) -> None:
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


def _load_osm(path: Path, origin: Origin, bbox: BBox | None, path_areas: bool) -> OsmMap:
    try:
        pending = _read_osm(path, path_areas)
    except (RuntimeError, OSError, ValueError, osmium.InvalidLocationError) as exc:
        raise InvalidInput("map", f"cannot read OSM file {path.name}: {exc}") from exc
    lon = np.frombuffer(pending.lon, dtype=np.float64)
    lat = np.frombuffer(pending.lat, dtype=np.float64)
    if not path.name.lower().endswith(".pbf") and (np.any(lon == 0.0) or np.any(lat == 0.0)):
        try:
            _check_exponent_coordinates(path)
        except (OSError, EOFError, ValueError) as exc:  # gzip / bz2 errors
            raise InvalidInput("map", f"cannot read OSM file {path.name}: {exc}") from exc
    frame = _frame_for(origin, bbox, lon, lat)
    xy = frame.from_geodetic(lat, lon, 0.0)[:, :2] if len(lon) else np.zeros((0, 2))
    stats = pending.stats
    return _finish(frame, _assemble(pending, xy, stats), stats, bbox, path)


def _geojson_key(feature: Mapping[str, Any], props: Mapping[str, Any], i: int) -> int:
    raw = feature.get("id", props.get("@id", props.get("id")))
    if isinstance(raw, str) and "/" in raw:
        try:
            return id_to_key(raw)
        except InvalidInput as exc:
            raise InvalidInput("map", f"features[{i}] has the id {raw!r}, not an OSM element "
                               "id such as 'way/123'") from exc
    if isinstance(raw, int):
        return osm_key("way", raw)
    return osm_key("way", -(i + 1))  # no OSM id: a negative, file-local one


_JSON_TYPES = {dict: "object", list: "array", str: "string", int: "number", float: "number",
               bool: "boolean", type(None): "null"}


def _geojson_features(doc: Any, name: str) -> list[Mapping[str, Any]]:
    """The Feature objects of a parsed GeoJSON document.

    Raises:
        InvalidInput: ``map``, when the document is not a FeatureCollection or Feature
            object, or a feature is no object.
    """
    def what(value: Any) -> str:
        return _JSON_TYPES.get(type(value), type(value).__name__)

    if not isinstance(doc, dict) or doc.get("type") not in ("FeatureCollection", "Feature"):
        got = f"an object of type {doc.get('type')!r}" if isinstance(doc, dict) \
            else f"a JSON {what(doc)}"
        raise InvalidInput("map", f"GeoJSON file {name}: expected a FeatureCollection or a "
                           f"Feature object at the top level, got {got}")
    items = [doc] if doc["type"] == "Feature" else doc.get("features")
    if not isinstance(items, list):
        raise InvalidInput("map", f"GeoJSON file {name}: 'features' must be an array, got "
                           f"{'nothing' if items is None else 'a JSON ' + what(items)}")
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise InvalidInput("map", f"GeoJSON file {name}: features[{i}] must be a Feature "
                               f"object, got a JSON {what(item)}")
        for member in ("properties", "geometry"):
            if not isinstance(item.get(member), dict | None):
                raise InvalidInput("map", f"GeoJSON file {name}: features[{i}].{member} must "
                                   f"be an object or null, got a JSON {what(item[member])}")
    return items


def _check_lonlat(lonlat: np.ndarray, feature: np.ndarray, name: str) -> None:
    """Reject GeoJSON coordinates that are no WGS84 degrees (non-finite or out of range)."""
    bad = ~np.isfinite(lonlat).all(axis=1)
    bad |= np.abs(lonlat[:, 0]) > 180.0
    bad |= np.abs(lonlat[:, 1]) > 90.0
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise InvalidInput("map", f"GeoJSON file {name}: features[{int(feature[k])}] has the "
                           f"coordinate [{lonlat[k, 0]}, {lonlat[k, 1]}], not a WGS84 "
                           "[lon, lat] in degrees (|lon| <= 180, |lat| <= 90)")


def _load_geojson(path: Path, origin: Origin, bbox: BBox | None) -> OsmMap:
    try:
        items = _geojson_features(json.loads(path.read_text(encoding="utf-8")), path.name)
        with np.errstate(invalid="ignore"):  # NaN coordinates: _check_lonlat names them
            geoms = [shapely.geometry.shape(f["geometry"]) if f.get("geometry") else None
                     for f in items]
    except RecursionError as exc:
        raise InvalidInput("map", f"cannot read GeoJSON file {path.name}: nested too "
                           "deeply") from exc
    except (OSError, ValueError, KeyError, TypeError, AttributeError,
            shapely.errors.GEOSException) as exc:
        raise InvalidInput("map", f"cannot read GeoJSON file {path.name}: {exc}") from exc
    stats = {k: 0 for k in STAT_KEYS}
    geo_arr = np.array([g if g is not None else shapely.Point() for g in geoms], dtype=object)
    lonlat, feature = shapely.get_coordinates(geo_arr, return_index=True)
    _check_lonlat(lonlat, feature, path.name)
    frame = _frame_for(origin, bbox, lonlat[:, 0], lonlat[:, 1])
    if len(lonlat):
        enu = frame.from_geodetic(lonlat[:, 1], lonlat[:, 0], 0.0)[:, :2]
        geo_arr = shapely.set_coordinates(geo_arr.copy(), enu)
    found: dict[FeatureKind, tuple[list[int], list[Any], list[dict[str, str]]]] = {
        "building": ([], [], []), "path": ([], [], [])}
    seen: set[int] = set()
    for i, (feature, geom) in enumerate(zip(items, geo_arr, strict=True)):
        props = feature.get("properties") or {}
        tags = {str(k): str(v) for k, v in props.items()
                if isinstance(v, str | int | float) and not isinstance(v, bool)}
        type_id = int(shapely.get_type_id(geom))
        kind: FeatureKind
        if _is_building(tags) and type_id in (3, 6):
            kind = "building"
        elif _is_path(tags) and type_id in (1, 3, 5, 6):
            kind = "path"
        else:
            continue
        key = _geojson_key(feature, props, i)
        if key in seen:
            stats["skipped_duplicate"] += 1
            continue
        seen.add(key)
        if type_id in (3, 6):
            geom = _repair(geom, stats)
        elif shapely.length(geom) <= 0.0:
            stats["skipped_degenerate"] += 1
            geom = None
        if geom is not None:
            found[kind][0].append(key)
            found[kind][1].append(geom)
            found[kind][2].append(tags)
    return _finish(frame, found, stats, bbox, path)


def load_map(path: str | Path, *, origin: Origin = None,
             bbox: Sequence[float] | None = None, path_area_relations: bool = False) -> OsmMap:
    """Load buildings and paths from an OSM or GeoJSON file.

    Args:
        path: ``.osm.pbf``/``.pbf``, ``.osm``/``.osm.gz``/``.osm.bz2`` (OSM XML)
            or ``.geojson``/``.json`` (Feature properties are the tags; ``id``
            like ``"way/123"``).
        origin: the ENU frame, or its ``(lat, lon)`` degrees; default the centre
            of ``bbox`` if given, else of the data's bounding box.
        bbox: keep only features intersecting ``(min_lon, min_lat, max_lon,
            max_lat)`` degrees.
        path_area_relations: read path-area multipolygon relations (pedestrian
            plazas: ``type=multipolygon`` with a ``highway``) as path areas. Off by
            default, where each is counted as ``skipped_path_area_relation``: on the
            bundled Vaduz map (two plazas) they change the simulator's recordings and
            the accuracy benchmark (Vaduz path association F1 0.97 -> 0.85 with
            ``bench/accuracy.py --quick``), which wants a look at how areas and the
            ways across them share the truth before they are read by default.

    Raises:
        InvalidInput: field ``map`` for an unreadable, malformed or unsupported
            file, or one with no buildings and no paths; a coordinate that is no
            WGS84 degree value (malformed text, non-finite, |lat| > 90, |lon| > 180)
            makes the whole file invalid rather than being skipped (OSM XML: checked
            on the nodes of the ways the map uses); ``bbox`` for a bad box.
    """
    p = Path(path)
    box = validate_bbox(bbox) if bbox is not None else None
    name = p.name.lower()
    if not p.is_file():
        raise InvalidInput("map", f"no such file: {p}")
    if name.endswith(GEOJSON_SUFFIXES):
        return _load_geojson(p, origin, box)
    if name.endswith(OSM_SUFFIXES):
        return _load_osm(p, origin, box, path_area_relations)
    raise InvalidInput("map", f"unsupported file type {p.name!r}; expected one of "
                       f"{', '.join(OSM_SUFFIXES + GEOJSON_SUFFIXES)}")
