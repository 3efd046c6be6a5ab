"""Loading OSM XML / PBF / GeoJSON: counts against an independent parse, repairs, errors."""

from __future__ import annotations

import gzip
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import shapely

from pgg.errors import InvalidInput
from pgg.osm import STAT_KEYS, OsmMap, load_map

DATA = Path(__file__).resolve().parents[2] / "data" / "osm"
SKIP_HIGHWAYS = {"proposed", "abandoned", "razed", "dismantled", "disused", "no"}


def _etree_counts(path: Path) -> dict[str, int]:
    """Count buildings/paths in an OSM XML file with xml.etree (independent of osmium)."""
    root = ET.fromstring(gzip.decompress(path.read_bytes()))
    nodes = {n.get("id") for n in root.iter("node")}
    buildings = named = paths = path_areas = 0
    for way in root.iter("way"):
        tags = {t.get("k"): t.get("v") for t in way.iter("tag")}
        refs = [nd.get("ref") for nd in way.iter("nd")]
        if not all(r in nodes for r in refs):
            continue
        if tags.get("building", "no") != "no":
            if len(refs) >= 4 and refs[0] == refs[-1]:
                buildings += 1
                named += "name" in tags
        elif "highway" in tags and tags["highway"] not in SKIP_HIGHWAYS:
            paths += 1
    for rel in root.iter("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.iter("tag")}
        if tags.get("type") == "multipolygon" and tags.get("building", "no") != "no":
            buildings += 1
            named += "name" in tags
        elif tags.get("type") == "multipolygon" and tags.get("highway", "no") not in SKIP_HIGHWAYS:
            path_areas += 1  # a pedestrian plaza: counted, not read by default
    return {"buildings": buildings, "named": named, "paths": paths, "path_areas": path_areas}


@pytest.mark.parametrize("name", ["vaduz_centre.osm.gz", "krems_centre.osm.gz"])
def test_xml_counts_match_independent_parse(name: str) -> None:
    m = load_map(DATA / name)
    expected = _etree_counts(DATA / name)
    assert len(m.buildings) == expected["buildings"]
    assert sum(1 for t in m.buildings.tags if "name" in t) == expected["named"]
    assert len(m.paths) == expected["paths"]
    assert m.stats["skipped_path_area_relation"] == expected["path_areas"]
    assert all(v == 0 for k, v in m.stats.items() if k != "skipped_path_area_relation")


def test_vaduz_extract_content() -> None:
    m = load_map(DATA / "vaduz_centre.osm.gz")
    names = set(m.buildings.names)
    assert {"Rathaus Vaduz", "Kunstmuseum Liechtenstein"} <= names
    surfaced_footways = [s for u, s in zip(m.paths.usage, m.paths.surface, strict=True)
                         if u == "footway" and s is not None]
    assert len(surfaced_footways) > 0
    # the frame origin defaults to the centre of the data's bounding box
    lonlat = m.frame.to_geodetic(np.zeros((1, 3)))[0]
    assert 47.13 < lonlat[0] < 47.15 and 9.51 < lonlat[1] < 9.54
    # ENU metres: the extract spans a few hundred metres around the origin
    bounds = shapely.total_bounds(m.buildings.geoms)
    assert np.all(np.abs(bounds) < 2000.0)
    assert m.buildings.geoms[0].geom_type in ("Polygon", "MultiPolygon")


def test_bundled_map_is_the_vaduz_extract() -> None:
    bundled = Path(__file__).resolve().parents[3] / "pgg" / "data" / "vaduz_centre.osm.gz"
    assert bundled.read_bytes() == (DATA / "vaduz_centre.osm.gz").read_bytes()


def test_pbf_loads() -> None:
    m = load_map(DATA / "andorra_la_vella.osm.pbf")
    assert len(m.buildings) > 50 and len(m.paths) > 20
    assert any(n is not None for n in m.buildings.names)


def _node(i: int, x: float, y: float) -> str:
    return f'<node id="{i}" lat="{47.14 + y * 1e-4:.7f}" lon="{9.52 + x * 1e-4:.7f}"/>'


def _way(i: int, refs: list[int], tags: dict[str, str]) -> str:
    nds = "".join(f'<nd ref="{r}"/>' for r in refs)
    tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
    return f'<way id="{i}">{nds}{tg}</way>'


def _relation(i: int, members: list[tuple[int, str]]) -> str:
    mem = "".join(f'<member type="way" ref="{r}" role="{role}"/>' for r, role in members)
    return (f'<relation id="{i}">{mem}<tag k="type" v="multipolygon"/>'
            f'<tag k="building" v="yes"/></relation>')


BROKEN_XML = "".join([
    "<?xml version='1.0' encoding='UTF-8'?><osm version=\"0.6\">",
    _node(1, 0, 0), _node(2, 1, 0), _node(3, 1, 1), _node(4, 0, 1),
    _node(5, 2, 0), _node(6, 3, 0), _node(7, 3, 1), _node(8, 2, 1),
    _node(9, 4, 0), _node(10, 5, 0), _node(11, 6, 0),
    _node(12, 0, 2), _node(13, 1, 2), _node(14, 1, 3),
    _way(100, [1, 2, 3, 4, 1], {"building": "yes", "name": "Good"}),      # kept
    _way(101, [12, 13, 14], {"building": "yes"}),                          # unclosed
    _way(102, [1, 2, 999, 1], {"building": "yes"}),                        # missing node
    _way(103, [5, 7, 6, 8, 5], {"building": "yes", "name": "Bowtie"}),     # self-intersects
    _way(104, [9, 10, 11, 9], {"building": "yes"}),                        # zero area
    _way(105, [12, 13, 14], {}),                                           # open outer
    _way(106, [1, 5, 9], {"highway": "footway", "surface": "sand"}),       # kept
    _way(107, [5, 6, 7, 8, 5], {"highway": "pedestrian", "area": "yes"}),  # kept, area
    _relation(200, []),                                                    # empty
    _relation(201, [(998, "outer")]),                                      # member missing
    _relation(202, [(105, "outer")]),                                      # unclosed
    "</osm>",
])


@pytest.fixture(scope="module")
def broken_map(tmp_path_factory: pytest.TempPathFactory) -> OsmMap:
    path = tmp_path_factory.mktemp("osm") / "broken.osm"
    path.write_text(BROKEN_XML, encoding="utf-8")
    return load_map(path)


@pytest.mark.parametrize(("counter", "expected"), [
    ("repaired_self_intersection", 1),
    ("skipped_missing_nodes", 1),
    ("skipped_unclosed", 2),
    ("skipped_empty_relation", 1),
    ("skipped_missing_members", 1),
    ("skipped_degenerate", 1),
])
def test_broken_geometry_is_counted(broken_map: OsmMap, counter: str, expected: int) -> None:
    assert broken_map.stats[counter] == expected


def test_broken_map_keeps_the_good_features(broken_map: OsmMap) -> None:
    m = broken_map
    assert set(STAT_KEYS) <= set(m.stats)
    assert m.buildings.ids == ["way/100", "way/103"]
    bowtie = m.buildings.geoms[1]
    assert bowtie.is_valid and bowtie.area > 0.0
    assert m.paths.ids == ["way/106", "way/107"]
    assert list(m.paths.is_area) == [False, True]
    assert m.paths.surface[0] == "sand"


@pytest.mark.parametrize(("name", "content"), [
    ("truncated.osm", b"<?xml version='1.0'?><osm version=\"0.6\"><node id=\"1\" lat="),
    ("garbage.osm.pbf", b"\x00\x01this is not a pbf file at all" * 10),
    ("garbage.osm.gz", b"not gzip"),
    ("bad.geojson", b"{\"type\": \"FeatureCollection\", \"features\": [ {"),
    ("wrong.geojson", b"{\"type\": \"FeatureCollection\", \"features\": [{\"geometry\": 5}]}"),
])
def test_malformed_file_is_invalid_input(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InvalidInput) as info:
        load_map(path)
    assert info.value.field == "map"


@pytest.mark.parametrize(("name", "content"), [
    ("nodes_only.osm", "<?xml version='1.0'?><osm version=\"0.6\">" + _node(1, 0, 0) + "</osm>"),
    ("empty.geojson", '{"type": "FeatureCollection", "features": []}'),
])
def test_map_without_features_is_invalid_input(tmp_path: Path, name: str, content: str) -> None:
    path = tmp_path / name
    path.write_text(content, encoding="utf-8")
    with pytest.raises(InvalidInput, match="contains no buildings or paths"):
        load_map(path)


@pytest.mark.parametrize("name", ["missing.osm", "map.shp"])
def test_missing_or_unsupported_file(tmp_path: Path, name: str) -> None:
    if name.endswith(".shp"):
        (tmp_path / name).write_bytes(b"x")
    with pytest.raises(InvalidInput) as info:
        load_map(tmp_path / name)
    assert info.value.field == "map"


def test_geojson_loading() -> None:
    m = load_map(DATA / "tiny.geojson")
    assert m.buildings.ids == ["way/101", "relation/7", "way/102"]
    assert m.buildings.names == ["Building K", "O", "Bowtie"]
    assert m.buildings.height_m[0] == pytest.approx(12.0)
    assert m.buildings.height_m[1] == pytest.approx(9.0)
    assert math.isnan(m.buildings.height_m[2])
    assert m.stats["repaired_self_intersection"] == 1
    assert m.paths.ids == ["way/201", "way/202"]
    assert m.paths.width_m[0] == pytest.approx(2.5)
    assert list(m.paths.is_area) == [False, True]
    # the 0.0004 deg x 0.0003 deg footprint of Building K, in metres (independent:
    # degrees of longitude shrink by cos(latitude))
    lat = math.radians(47.14015)
    expected_area = (0.0004 * 111_320 * math.cos(lat)) * (0.0003 * 111_132)
    assert m.buildings.geoms[0].area == pytest.approx(expected_area, rel=5e-3)


def test_bbox_filters_and_sets_origin() -> None:
    bbox = (9.5199, 47.1399, 9.5206, 47.1404)
    m = load_map(DATA / "tiny.geojson", bbox=bbox)
    assert m.buildings.ids == ["way/101"]
    assert m.frame.lat0_deg == pytest.approx(47.14015)
    with pytest.raises(InvalidInput) as info:
        load_map(DATA / "tiny.geojson", bbox=(9.53, 47.14, 9.52, 47.15))
    assert info.value.field == "bbox"


def test_explicit_origin() -> None:
    m = load_map(DATA / "tiny.geojson", origin=(47.14, 9.52))
    assert (m.frame.lat0_deg, m.frame.lon0_deg) == (47.14, 9.52)
    # the south-west corner of Building K is the origin
    assert shapely.bounds(m.buildings.geoms[0])[:2] == pytest.approx([0.0, 0.0], abs=1e-6)


def test_bundled_map_constant_loads() -> None:
    from pgg.osm import BUNDLED_MAP

    assert "Rathaus Vaduz" in load_map(BUNDLED_MAP).buildings.names


def _triangle_xml(lat: str = "47.14", lon: str = "9.52") -> str:
    """A one-building map whose first node has the coordinate text given."""
    return ("<?xml version='1.0'?><osm version=\"0.6\">"
            f'<node id="1" lat="{lat}" lon="{lon}"/>' + _node(2, 1, 0) + _node(3, 1, 1)
            + _way(100, [1, 2, 3, 1], {"building": "yes"}) + "</osm>")


@pytest.mark.parametrize(("lat", "lon", "reason"), [
    ("abc", "9.52", "wrong format for coordinate"),       # osmium's own parse errors
    ("nan", "9.52", "wrong format for coordinate"),
    ("+47.1", "9.52", "wrong format for coordinate"),
    ("1e10", "9.52", "wrong format for coordinate"),
    ("91", "9.52", "outside WGS84: lat 91.0"),            # parsed, out of range
    ("-90.5", "9.52", "outside WGS84: lat -90.5"),
    ("47.14", "180.1", "lon 180.1"),
    ("1e400", "9.52", "lat='1e400' is not a WGS84 degree"),  # libosmium reads 0
    ("47.14", "-2e300", "lon='-2e300' is not a WGS84 degree"),
])
@pytest.mark.parametrize("suffix", [".osm", ".osm.gz"])
def test_a_bad_coordinate_is_invalid_input(tmp_path: Path, lat: str, lon: str, reason: str,
                                           suffix: str) -> None:
    path = tmp_path / f"bad{suffix}"
    data = _triangle_xml(lat, lon).encode()
    path.write_bytes(gzip.compress(data) if suffix.endswith(".gz") else data)
    with pytest.raises(InvalidInput, match="map: ") as info:
        load_map(path)
    assert info.value.field == "map"
    assert reason in info.value.reason


@pytest.mark.parametrize(("lat", "lon"), [("47.14e0", "9.52"), ("0", "9.52"),
                                          ("0.0000001", "0"), ("4714E-2", "0.0")])
def test_coordinates_with_exponents_or_at_zero_load(tmp_path: Path, lat: str, lon: str) -> None:
    """In-range coordinates load, whatever their notation (also exactly 0, which makes the
    loader look for overflowing exponents)."""
    path = tmp_path / "ok.osm"
    path.write_text(_triangle_xml(lat, lon), encoding="utf-8")
    m = load_map(path, origin=(47.14, 9.52))
    assert m.buildings.ids == ["way/100"]
    want_lat, want_lon = float(lat), float(lon)
    x0, y0 = m.frame.from_geodetic(np.array([want_lat]), np.array([want_lon]), 0.0)[0, :2]
    assert shapely.get_coordinates(m.buildings.geoms[0])[0] == pytest.approx([x0, y0], abs=0.01)


def _geojson_triangle(coords: str) -> str:
    return ('{"type": "Feature", "properties": {"building": "yes"}, "geometry": '
            f'{{"type": "Polygon", "coordinates": [{coords}]}}}}')


@pytest.mark.parametrize(("content", "reason"), [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (_geojson_triangle("[" * 5000 + "]" * 5000), "nested too deeply"),
    ("[]", "expected a FeatureCollection or a Feature object at the top level, got a JSON "
           "array"),
    ('"x"', "got a JSON string"),
    ('{"type": "Polygon", "coordinates": []}', "got an object of type 'Polygon'"),
    ('{"type": "FeatureCollection", "features": {}}', "'features' must be an array"),
    ('{"type": "FeatureCollection", "features": [[1, 2]]}',
     "features[0] must be a Feature object, got a JSON array"),
    ('{"type": "Feature", "properties": [1], "geometry": null}',
     "features[0].properties must be an object or null, got a JSON array"),
    (_geojson_triangle("[[9.52, 47.14], [9.53, 47.14], [9.53, 47.15], [9.52, 47.14]]")
     .replace('"type": "Feature",', '"type": "Feature", "id": "shop/7",'),
     "features[0] has the id 'shop/7', not an OSM element id"),
    (_geojson_triangle("[[9.52, 47.14], [9.53, 47.14], [9.53, 1e400], [9.52, 47.14]]"),
     "[9.53, inf], not a WGS84"),
    (_geojson_triangle("[[9.52, 47.14], [9.53, 47.14], [9.53, NaN], [9.52, 47.14]]"),
     "not a WGS84"),
    (_geojson_triangle("[[9.52, 91.0], [9.53, 47.14], [9.53, 47.15], [9.52, 91.0]]"),
     "[9.52, 91.0], not a WGS84"),
    (_geojson_triangle("[[189.52, 47.1], [9.53, 47.14], [9.53, 47.15], [189.52, 47.1]]"),
     "[189.52, 47.1], not a WGS84"),
])
def test_a_bad_geojson_document_is_invalid_input(tmp_path: Path, content: str,
                                                 reason: str) -> None:
    path = tmp_path / "bad.geojson"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(InvalidInput) as info:
        load_map(path)
    assert info.value.field == "map"
    assert reason in info.value.reason, info.value.reason


def test_a_repeated_element_is_kept_once_and_counted(tmp_path: Path) -> None:
    """The same way or relation written twice (as after concatenating two extracts) is
    one feature, not two; the first copy is kept."""
    body = BROKEN_XML.removesuffix("</osm>")
    repeated = (_way(100, [1, 2, 3, 4, 1], {"building": "yes", "name": "Second copy"})
                + _way(106, [1, 5, 9], {"highway": "footway"}) + _relation(202, [(105, "outer")])
                + _way(105, [12, 13, 14], {}))
    path = tmp_path / "repeated.osm"
    path.write_text(body + repeated + "</osm>", encoding="utf-8")
    m = load_map(path)
    assert m.buildings.ids == ["way/100", "way/103"]
    assert m.buildings.names[0] == "Good"
    assert m.paths.ids == ["way/106", "way/107"]
    assert m.paths.surface[0] == "sand"
    assert m.stats["skipped_duplicate"] == 4
    assert m.stats["skipped_unclosed"] == 2  # relation 202 counted once, as before


def test_a_concatenated_extract_loads_as_the_extract(tmp_path: Path) -> None:
    root = ET.fromstring(gzip.decompress((DATA / "vaduz_centre.osm.gz").read_bytes()))
    elements = list(root)
    root.extend(ET.fromstring(ET.tostring(e)) for e in elements)  # every element twice
    path = tmp_path / "twice.osm"
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    once, twice = load_map(DATA / "vaduz_centre.osm.gz"), load_map(path)
    assert twice.buildings.ids == once.buildings.ids
    assert twice.paths.ids == once.paths.ids
    # independent count of the elements the loader reads: building and path ways, the
    # ways of building multipolygons, and the building and path-area multipolygons
    mps = [(r, {t.get("k"): t.get("v") for t in r.iter("tag")}) for r in elements
           if r.tag == "relation"]
    mps = [(r, tags) for r, tags in mps if tags.get("type") == "multipolygon"]
    rels = [r for r, tags in mps if tags.get("building", "no") != "no"]
    plazas = [r for r, tags in mps if tags.get("building", "no") == "no"
              and tags.get("highway", "no") not in SKIP_HIGHWAYS]
    members = {m.get("ref") for r in rels for m in r.iter("member") if m.get("type") == "way"}
    used_ways = 0
    for w in (e for e in elements if e.tag == "way"):
        tags = {t.get("k"): t.get("v") for t in w.iter("tag")}
        used_ways += (tags.get("building", "no") != "no" or w.get("id") in members
                      or tags.get("highway", "no") not in SKIP_HIGHWAYS)
    assert twice.stats["skipped_duplicate"] == used_ways + len(rels) + len(plazas)
    assert once.stats["skipped_duplicate"] == 0
    assert {**twice.stats, "skipped_duplicate": 0} == once.stats


def test_a_repeated_geojson_feature_is_kept_once(tmp_path: Path) -> None:
    import json

    doc = json.loads((DATA / "tiny.geojson").read_text(encoding="utf-8"))
    n = len(doc["features"]) - 1  # its bench (a node) is neither building nor path
    doc["features"] = doc["features"] + doc["features"]
    path = tmp_path / "twice.geojson"
    path.write_text(json.dumps(doc), encoding="utf-8")
    once, twice = load_map(DATA / "tiny.geojson"), load_map(path)
    assert twice.buildings.ids == once.buildings.ids
    assert twice.paths.ids == once.paths.ids
    assert twice.stats["skipped_duplicate"] == n
    assert twice.stats["repaired_self_intersection"] == 1


def _rel(i: int, members: list[tuple[str, int, str]], tags: dict[str, str]) -> str:
    mem = "".join(f'<member type="{t}" ref="{r}" role="{role}"/>' for t, r, role in members)
    tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
    return f'<relation id="{i}">{mem}{tg}</relation>'


_GRID = "".join(_node(10 * y + x + 1, x, y) for y in range(6) for x in range(6))


def _n(x: int, y: int) -> int:
    """Id of the grid node at (x, y) (1e-4 degrees apart, from 47.14 N 9.52 E)."""
    return 10 * y + x + 1


RELATIONS_XML = "".join([
    "<?xml version='1.0'?><osm version=\"0.6\">", _GRID,
    # a plaza as a closed area=yes way, and the same plaza as a multipolygon of two
    # outer ways with a building as its hole
    _way(300, [_n(0, 0), _n(3, 0), _n(3, 3), _n(0, 3), _n(0, 0)],
         {"highway": "pedestrian", "area": "yes"}),
    _way(301, [_n(0, 0), _n(3, 0), _n(3, 3)], {}),
    _way(302, [_n(3, 3), _n(0, 3), _n(0, 0)], {}),
    _way(303, [_n(1, 1), _n(2, 1), _n(2, 2), _n(1, 2), _n(1, 1)], {"building": "yes"}),
    _rel(400, [("way", 301, "outer"), ("way", 302, "outer"), ("way", 303, "inner")],
         {"type": "multipolygon", "highway": "pedestrian", "name": "Platz"}),
    # type=building: an untagged outline way carries the relation's building
    _way(310, [_n(4, 0), _n(5, 0), _n(5, 1), _n(4, 1), _n(4, 0)], {}),
    _way(311, [_n(4, 0), _n(5, 0), _n(5, 1), _n(4, 0)], {"building:part": "yes"}),
    _rel(410, [("way", 310, "outline"), ("way", 311, "part")],
         {"type": "building", "building": "school", "name": "Schule"}),
    # type=building whose outline is a building way itself: no second building
    _way(320, [_n(4, 2), _n(5, 2), _n(5, 3), _n(4, 3), _n(4, 2)], {"building": "yes"}),
    _rel(420, [("way", 320, "outline")], {"type": "building", "name": "Twice?"}),
    # ... whose outline is a building multipolygon: that one is the building
    _way(330, [_n(4, 4), _n(5, 4), _n(5, 5), _n(4, 5), _n(4, 4)], {}),
    _rel(430, [("way", 330, "outer")], {"type": "multipolygon", "building": "yes"}),
    _rel(431, [("relation", 430, "outline")], {"type": "building"}),
    # skipped and counted: an outline missing from the file, an untagged outline
    # multipolygon, no outline at all
    _rel(440, [("way", 999, "outline")], {"type": "building"}),
    _rel(441, [("relation", 998, "outline")], {"type": "building"}),
    _rel(442, [("way", 311, "part")], {"type": "building"}),
    "</osm>",
])


@pytest.fixture(scope="module")
def relations_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("osm") / "relations.osm"
    path.write_text(RELATIONS_XML, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def relations_map(relations_file: Path) -> OsmMap:
    return load_map(relations_file)


def test_a_multipolygon_plaza_is_counted_by_default(relations_map: OsmMap) -> None:
    assert relations_map.paths.ids == ["way/300"]
    assert relations_map.stats["skipped_path_area_relation"] == 1


def test_a_multipolygon_plaza_is_a_path_area_when_asked_for(relations_file: Path) -> None:
    m = load_map(relations_file, path_area_relations=True)
    assert m.stats["skipped_path_area_relation"] == 0
    assert m.paths.ids == ["way/300", "relation/400"]
    assert list(m.paths.is_area) == [True, True]
    assert m.paths.names[1] == "Platz" and m.paths.usage[1] == "pedestrian"
    way, rel = m.paths.geoms
    hole = m.buildings.geoms[m.buildings.ids.index("way/303")]
    # the relation is the closed way's polygon with the building cut out
    assert shapely.equals(rel, shapely.difference(way, hole))
    assert rel.area == pytest.approx(way.area - hole.area, rel=1e-9)
    assert len(rel.interiors) == 1


def test_type_building_relations_use_their_outline(relations_map: OsmMap) -> None:
    m = relations_map
    assert sorted(m.buildings.ids) == sorted(["way/303", "way/320", "relation/410",
                                              "relation/430"])
    school = m.buildings.ids.index("relation/410")
    assert m.buildings.names[school] == "Schule" and m.buildings.usage[school] == "school"
    outline = shapely.Polygon(shapely.get_coordinates(m.buildings.geoms[school]))
    assert m.buildings.geoms[school].area == pytest.approx(outline.area)
    assert m.stats["skipped_missing_members"] == 1  # relation 440
    assert m.stats["skipped_empty_relation"] == 2  # 441, 442


def test_the_bundled_map_counts_its_pedestrian_plazas() -> None:
    """Peter-Kaiser-Platz (relation 6295483) is a multipolygon around the government
    building: counted by default, and a walkable area without the building in it when
    read."""
    assert load_map(DATA / "vaduz_centre.osm.gz").stats["skipped_path_area_relation"] == 2
    m = load_map(DATA / "vaduz_centre.osm.gz", path_area_relations=True)
    i = m.paths.ids.index("relation/6295483")
    assert m.paths.names[i] == "Peter-Kaiser-Platz" and m.paths.is_area[i]
    assert "relation/6300002" in m.paths.ids
    government = m.buildings.geoms[m.buildings.ids.index("way/240862251")]
    assert m.paths.geoms[i].intersection(government).area < 1e-6 * government.area


@pytest.mark.parametrize("suffix", [".osm.gz", ".osm.bz2"])
def test_a_file_that_inflates_past_the_limit_is_invalid_input(tmp_path: Path,
                                                              suffix: str) -> None:
    """A small compressed file may hold a huge XML document (whitespace compresses a
    thousandfold); it is refused once the inflated bytes pass the limit."""
    import bz2

    xml = _triangle_xml().replace("</osm>", " " * 4_000_000 + "</osm>").encode()
    packed = gzip.compress(xml) if suffix == ".osm.gz" else bz2.compress(xml)
    assert len(packed) < len(xml) // 100
    path = tmp_path / f"bomb{suffix}"
    path.write_bytes(packed)
    with pytest.raises(InvalidInput) as info:
        load_map(path, max_inflated_bytes=len(xml) - 1)
    assert info.value.field == "map"
    assert (f"inflates to more than {len(xml) - 1} bytes of OSM XML (the limit "
            "PGG_MAX_MAP_DECOMPRESSED_BYTES)") in info.value.reason
    assert load_map(path, max_inflated_bytes=len(xml)).buildings.ids == ["way/100"]
    assert load_map(path).buildings.ids == ["way/100"]  # no limit


def test_a_corrupt_gzip_stream_is_invalid_input(tmp_path: Path) -> None:
    path = tmp_path / "cut.osm.gz"
    path.write_bytes(gzip.compress(_triangle_xml().encode())[:-12])
    with pytest.raises(InvalidInput) as info:
        load_map(path, max_inflated_bytes=10**6)
    assert info.value.field == "map" and "cannot read OSM file cut.osm.gz" in info.value.reason
