"""Read OSM XML / PBF (pyosmium) and GeoJSON files into an :class:`OsmMap`.

OSM files are read by :func:`pgg.osm.reader.read_osm` (which elements are read,
which are skipped, the checks on coordinates); ways and multipolygons are
assembled here rather than by osmium's area handler, so that every repair or skip
is counted in :attr:`OsmMap.stats` instead of being dropped silently. All node
coordinates are projected to the map's ENU frame once, in one vectorized call.

:func:`read_map_parts` is the loading without the map's spatial indexes
(:class:`MapParts`), which :mod:`pgg.osm.isolated` runs in a child process.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import osmium
import shapely

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame
from pgg.osm.bbox import BBox, bbox_centre, bbox_polygon_enu, lon_centre, validate_bbox
from pgg.osm.features import FeatureKind, FeatureSet, id_to_key, osm_key
from pgg.osm.map import STAT_KEYS, OsmMap
from pgg.osm.reader import (
    STREAM_ERRORS,
    Pending,
    check_exponent_coordinates,
    check_inflated_size,
    is_building,
    is_path,
    read_osm,
)

OSM_SUFFIXES = (".osm.pbf", ".pbf", ".osm", ".osm.gz", ".osm.bz2")
GEOJSON_SUFFIXES = (".geojson", ".json")
#: polygons below this area (m^2) count as degenerate.
MIN_AREA_M2 = 1e-3

Origin = EnuFrame | tuple[float, float] | None

#: the package's bundled default map: Vaduz centre (© OpenStreetMap contributors, ODbL 1.0).
BUNDLED_MAP = Path(__file__).resolve().parents[1] / "data" / "vaduz_centre.osm.gz"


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


def _assemble(pending: Pending, xy: np.ndarray, stats: dict[str, int],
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


@dataclass(frozen=True)
class MapParts:
    """A loaded map before its spatial indexes are built: :class:`OsmMap`'s fields."""

    frame: EnuFrame
    buildings: FeatureSet
    paths: FeatureSet
    stats: dict[str, int]
    source: Path | None

    def to_map(self) -> OsmMap:
        """The map, its spatial indexes built now."""
        return OsmMap(frame=self.frame, buildings=self.buildings, paths=self.paths,
                      stats=self.stats, source=self.source)


def _finish(frame: EnuFrame, found: Mapping[FeatureKind, tuple[list[int], list[Any],
                                                                 list[dict[str, str]]]],
            stats: dict[str, int], bbox: BBox | None, source: Path) -> MapParts:
    sets = {kind: FeatureSet.from_tags(kind, *found[kind]) for kind in ("building", "path")}
    if bbox is not None:
        box = bbox_polygon_enu(frame, bbox)
        sets = {k: s.subset(shapely.intersects(s.geoms, box)) for k, s in sets.items()}
    if len(sets["building"]) == 0 and len(sets["path"]) == 0:
        raise InvalidInput("map", "contains no buildings or paths")
    return MapParts(frame=frame, buildings=sets["building"], paths=sets["path"], stats=stats,
                    source=source)


def _load_osm(path: Path, origin: Origin, bbox: BBox | None, path_areas: bool,
              max_inflated_bytes: int | None) -> MapParts:
    try:
        if max_inflated_bytes is not None:
            check_inflated_size(path, max_inflated_bytes)
        pending = read_osm(path, path_areas)
    except (RuntimeError, *STREAM_ERRORS, osmium.InvalidLocationError) as exc:
        raise InvalidInput("map", f"cannot read OSM file {path.name}: {exc}") from exc
    lon = np.frombuffer(pending.lon, dtype=np.float64)
    lat = np.frombuffer(pending.lat, dtype=np.float64)
    if not path.name.lower().endswith(".pbf") and (np.any(lon == 0.0) or np.any(lat == 0.0)):
        try:
            check_exponent_coordinates(path)
        except STREAM_ERRORS as exc:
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


def _load_geojson(path: Path, origin: Origin, bbox: BBox | None) -> MapParts:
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
        if is_building(tags) and type_id in (3, 6):
            kind = "building"
        elif is_path(tags) and type_id in (1, 3, 5, 6):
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
             bbox: Sequence[float] | None = None, path_area_relations: bool = False,
             max_inflated_bytes: int | None = None) -> OsmMap:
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
        max_inflated_bytes: refuse a ``.osm.gz``/``.osm.bz2`` file that inflates to
            more OSM XML than this (bytes; None: no limit). A gzip file may inflate
            a thousandfold (2 MB of whitespace to 2 GiB); counted in a first pass that
            keeps nothing.

    Raises:
        InvalidInput: field ``map`` for an unreadable, malformed or unsupported
            file, or one with no buildings and no paths; a coordinate that is no
            WGS84 degree value (malformed text, non-finite, |lat| > 90, |lon| > 180)
            makes the whole file invalid rather than being skipped (OSM XML: checked
            on the nodes of the ways the map uses); ``bbox`` for a bad box.
    """
    return read_map_parts(path, origin=origin, bbox=bbox,
                          path_area_relations=path_area_relations,
                          max_inflated_bytes=max_inflated_bytes).to_map()


def read_map_parts(path: str | Path, *, origin: Origin = None,
                   bbox: Sequence[float] | None = None, path_area_relations: bool = False,
                   max_inflated_bytes: int | None = None) -> MapParts:
    """:func:`load_map` up to the spatial indexes (the same arguments and errors)."""
    p = Path(path)
    box = validate_bbox(bbox) if bbox is not None else None
    name = p.name.lower()
    if not p.is_file():
        raise InvalidInput("map", f"{p} is a directory, not a map file" if p.is_dir()
                           else f"no such file: {p}")
    if name.endswith(GEOJSON_SUFFIXES):
        return _load_geojson(p, origin, box)
    if name.endswith(OSM_SUFFIXES):
        return _load_osm(p, origin, box, path_area_relations, max_inflated_bytes)
    raise InvalidInput("map", f"unsupported file type {p.name!r}; expected one of "
                       f"{', '.join(OSM_SUFFIXES + GEOJSON_SUFFIXES)}")
