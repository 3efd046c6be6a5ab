"""Maps and boxes across the antimeridian (Fiji, Chukotka, the Aleutians).

A map whose nodes lie on both sides of longitude 180 was centred on longitude 0
(the mean of -179.9 and 179.9), so its ENU frame sat on the far side of the earth
and a robot's poses there were rejected (``alt_m`` of 890 km) or off the map.
Golden values come from pyproj's geodesics (``pyproj.Geod``), not pgg's frames.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pyproj
import pytest
import shapely

from pgg.errors import InvalidInput
from pgg.osm import load_map
from pgg.osm.bbox import bbox_centre, bbox_polygon_enu, lon_centre, validate_bbox
from pgg.osm.clip import clip_file
from pgg.osm.features import key_to_id
from pgg.pipeline import LocalGrounding, Pipeline
from pgg.schemas import GroundedResult
from pgg.sim import ScenarioConfig, simulate
from pgg.state import MemoryStore

GEOD = pyproj.Geod(ellps="WGS84")
LAT = -16.5  # Taveuni, Fiji: the 180th meridian crosses the island


def _node(i: int, lat: float, lon: float) -> str:
    return f'<node id="{i}" lat="{lat:.7f}" lon="{lon:.7f}"/>'


def _footprint(way_id: int, first_node: int, lat: float, lon_w: float, lon_e: float,
               name: str) -> tuple[list[str], str]:
    """A rectangle 20 m north-south from ``lon_w`` east to ``lon_e``."""
    d = 20.0 / 110_574.0
    corners = [(lat, lon_w), (lat, lon_e), (lat + d, lon_e), (lat + d, lon_w)]
    nodes = [_node(first_node + k, la, lo) for k, (la, lo) in enumerate(corners)]
    refs = "".join(f'<nd ref="{first_node + k}"/>' for k in (0, 1, 2, 3, 0))
    way = (f'<way id="{way_id}">{refs}<tag k="building" v="yes"/>'
           f'<tag k="name" v="{name}"/><tag k="building:levels" v="2"/></way>')
    return nodes, way


def _dateline_map(path: Path) -> Path:
    """A footway from 179.9996 E to 179.9996 W (~85 m) with a building on each side
    and one across the meridian."""
    nodes = [_node(1, LAT, 179.9996), _node(2, LAT, 180.0), _node(3, LAT, -179.9996)]
    ways = ['<way id="100"><nd ref="1"/><nd ref="2"/><nd ref="3"/>'
            '<tag k="highway" v="footway"/><tag k="name" v="Dateline Walk"/></way>']
    for way_id, first, lat, lon_w, lon_e, name in (
            (200, 10, LAT + 0.0001, 179.9993, 179.9997, "East Hall"),
            (201, 20, LAT + 0.0001, -179.9997, -179.9993, "West Hall"),
            (202, 30, LAT - 0.0003, 179.9998, -179.9998, "Meridian House")):
        n, w = _footprint(way_id, first, lat, lon_w, lon_e, name)
        nodes += n
        ways.append(w)
    path.write_text('<?xml version="1.0"?>\n<osm version="0.6">\n' + "\n".join(nodes + ways)
                    + "\n</osm>\n", encoding="utf-8")
    return path


def test_lon_centre_takes_the_shortest_arc() -> None:
    assert lon_centre([10.0, 11.0]) == pytest.approx(10.5)
    assert lon_centre([179.9, -179.9]) == pytest.approx(-180.0)
    # 170 E to 170 W through 180: 20 degrees, centred on 180
    assert lon_centre([-170.0, 170.0, 175.0]) == pytest.approx(-180.0)
    # 179.5 E east to 178 W: 2.5 degrees, centred 1.25 past 179.5 E
    assert lon_centre([-179.0, -178.0, 179.5]) == pytest.approx(-179.25)
    assert lon_centre([5.0]) == 5.0
    # OSM splits ways at the antimeridian: nodes at exactly +180 are -180
    assert lon_centre([-170.0, 180.0]) == pytest.approx(-175.0)
    assert lon_centre([-179.9, -179.8, 180.0]) == pytest.approx(-179.9)
    assert lon_centre([170.0, 180.0]) == pytest.approx(175.0)
    # a map that does not cross keeps the plain midpoint, to the bit
    assert lon_centre([9.52, 9.5234567]) == (9.52 + 9.5234567) / 2
    assert bbox_centre((9.5, 47.1, 9.6, 47.2)) == ((47.1 + 47.2) / 2, (9.5 + 9.6) / 2)


def test_a_box_across_the_antimeridian_is_accepted_and_centred_on_180() -> None:
    box = validate_bbox((179.9, -16.6, -179.9, -16.4))
    lat, lon = bbox_centre(box)
    assert lat == pytest.approx(-16.5)
    assert abs(lon) == pytest.approx(180.0)
    # swapped longitudes (a box 359.99 degrees wide) and a box of no width stay errors
    for bad in ((9.53, 47.13, 9.52, 47.14), (180.0, 0.0, -180.0, 1.0), (10.0, 0.0, 10.0, 1.0)):
        with pytest.raises(InvalidInput) as info:
            validate_bbox(bad)
        assert info.value.field == "bbox"
        assert "antimeridian" in info.value.reason


def test_crossing_box_polygon_has_the_geodesic_size(tmp_path: Path) -> None:
    m = load_map(_dateline_map(tmp_path / "d.osm"))
    box = (179.99, -16.51, -179.99, -16.49)
    poly = bbox_polygon_enu(m.frame, box)
    lons = [179.99, -179.99, -179.99, 179.99]
    lats = [-16.51, -16.51, -16.49, -16.49]
    area, _ = GEOD.polygon_area_perimeter(lons, lats)
    assert poly.area == pytest.approx(abs(area), rel=2e-3)
    width = GEOD.inv(179.99, -16.5, -179.99, -16.5)[2]
    assert poly.bounds[2] - poly.bounds[0] == pytest.approx(width, rel=2e-3)
    assert poly.contains(shapely.Point(0.0, 0.0))


def test_a_dateline_map_is_centred_on_180_with_true_sizes(tmp_path: Path) -> None:
    m = load_map(_dateline_map(tmp_path / "dateline.osm"))
    assert abs(m.frame.lon0_deg) == pytest.approx(180.0)
    by_name = {t["name"]: g for t, g in zip(m.buildings.tags, m.buildings.geoms, strict=True)}
    # Meridian House spans the meridian: one polygon 0.0004 deg (~43 m) wide, not 360 deg
    width = GEOD.inv(179.9998, LAT, -179.9998, LAT)[2]
    minx, _, maxx, _ = by_name["Meridian House"].bounds
    assert maxx - minx == pytest.approx(width, rel=1e-3)
    assert minx < 0.0 < maxx
    # East Hall lies east of the meridian's far (western) side: negative x, West Hall positive
    assert by_name["East Hall"].centroid.x < 0.0 < by_name["West Hall"].centroid.x
    footway = m.paths.geoms[0]
    assert footway.length == pytest.approx(GEOD.inv(179.9996, LAT, -179.9996, LAT)[2],
                                           rel=1e-3)


def test_clip_across_the_antimeridian(tmp_path: Path) -> None:
    src = _dateline_map(tmp_path / "dateline.osm")
    out = tmp_path / "clip.osm"
    # a box holding only the western side (179.9996 W .. 179.9990 W)
    counts = clip_file(src, (-179.9996, LAT - 0.001, -179.999, LAT + 0.001), out)
    assert counts["ways"] >= 2
    names = {t.get("name") for t in load_map(out).buildings.tags}
    assert names == {"West Hall"}
    # a box across the meridian holds all three buildings and the footway
    clip_file(src, (179.9990, LAT - 0.001, -179.9990, LAT + 0.001), out)
    clipped = load_map(out)
    assert {t.get("name") for t in clipped.buildings.tags} == {
        "East Hall", "West Hall", "Meridian House"}
    assert len(clipped.paths) == 1


def _write(path: Path, nodes: list[str], ways: list[str]) -> Path:
    path.write_text('<?xml version="1.0"?><osm version="0.6">' + "".join(nodes + ways)
                    + "</osm>", encoding="utf-8")
    return path


def test_clip_keeps_nodes_and_ways_on_the_box_edge(tmp_path: Path) -> None:
    # a tagged node and a way's first node exactly on max_lon
    src = _write(tmp_path / "edge.osm",
                 [_node(1, 47.5, 8.9125127).replace("/>", '><tag k="amenity" v="bench"/></node>'),
                  _node(2, 47.5, 8.95)],
                 ['<way id="7"><nd ref="1"/><nd ref="2"/><tag k="highway" v="footway"/></way>'])
    assert clip_file(src, (8.6022018, 47.0, 8.9125127, 48.0), tmp_path / "c.osm") == {
        "nodes": 1, "ways": 1, "relations": 0}
    # the same on a box across the antimeridian, at its western and eastern edges
    src = _write(tmp_path / "edge180.osm",
                 [_node(1, LAT, 179.9).replace("/>", '><tag k="amenity" v="bench"/></node>'),
                  _node(2, LAT, -179.9).replace("/>", '><tag k="amenity" v="bench"/></node>')],
                 [])
    assert clip_file(src, (179.9, LAT - 1, -179.9, LAT + 1), tmp_path / "c.osm")["nodes"] == 2


def test_clip_ignores_ways_on_the_far_side_of_the_earth(tmp_path: Path) -> None:
    # a box in Kansas and a short footway in Xinjiang, 180 degrees away
    src = _write(tmp_path / "far.osm",
                 [_node(1, 38.5, 79.9), _node(2, 38.51, 80.1),
                  _node(3, 38.5, -100.08), _node(4, 38.51, -100.02)],
                 ['<way id="7"><nd ref="1"/><nd ref="2"/><tag k="highway" v="footway"/></way>',
                  '<way id="8"><nd ref="3"/><nd ref="4"/><tag k="highway" v="footway"/></way>'])
    out = tmp_path / "c.osm"
    assert clip_file(src, (-100.1, 38.0, -100.0, 39.0), out)["ways"] == 1
    assert [key_to_id(k) for k in load_map(out).paths.keys] == ["way/8"]
    # a way across 180 whose nodes lie outside a box that it crosses
    src = _write(tmp_path / "across.osm", [_node(1, LAT, 179.5), _node(2, LAT, -179.5)],
                 ['<way id="9"><nd ref="1"/><nd ref="2"/><tag k="highway" v="footway"/></way>'])
    assert clip_file(src, (179.9, LAT - 1, -179.9, LAT + 1), out)["ways"] == 1
    assert clip_file(src, (179.6, LAT - 1, 179.8, LAT + 1), out)["ways"] == 1
    assert clip_file(src, (-179.8, LAT - 1, -179.6, LAT + 1), out)["ways"] == 1
    assert clip_file(src, (10.0, LAT - 1, 11.0, LAT + 1), out)["ways"] == 0


def test_clip_keeps_a_way_crossing_the_box_with_no_node_inside(tmp_path: Path) -> None:
    # nodes 0.5 deg west and east of a box 10-11 E: only the edge crosses it
    src = tmp_path / "long.osm"
    src.write_text('<?xml version="1.0"?><osm version="0.6">'
                   + _node(1, 47.0, 9.5) + _node(2, 47.0, 11.5)
                   + '<way id="7"><nd ref="1"/><nd ref="2"/><tag k="highway" v="footway"/></way>'
                   + "</osm>", encoding="utf-8")
    counts = clip_file(src, (10.0, 46.9, 11.0, 47.1), tmp_path / "c.osm")
    assert counts["ways"] == 1


def test_a_robot_on_the_dateline_is_grounded(tmp_path: Path) -> None:
    osm_map = load_map(_dateline_map(tmp_path / "dateline.osm"))
    recording = simulate(osm_map, ScenarioConfig(), seed=1, minutes=1.0)
    lons = [f.pose.lon_deg for w in recording.windows for f in w.frames]
    assert all(-180.0 <= lon <= 180.0 for lon in lons)
    assert min(lons) < 0.0 < max(lons)  # the robot walks across the meridian
    pipe = Pipeline(MemoryStore(), LocalGrounding(osm_map))

    async def run() -> list[GroundedResult]:
        return [GroundedResult.model_validate_json((await pipe.submit(w)).body)
                for w in recording.windows]

    results = asyncio.run(run())
    assert not any(r.skipped.get("off_map") for r in results)
    truth = {t["window_id"]: t for t in recording.truth}
    right = {"building": 0, "path": 0}
    for r in results:
        for kind in right:
            sure = {f.osm_id for f in r.facts if f.kind == kind and f.osm_id
                    and (f.probability or 0.0) >= 0.5}
            want = set(truth[r.window_id][f"{kind}s_visible"])
            assert sure <= want, (r.window_id, kind, sure, want)
            right[kind] += len(sure)
    assert right["path"] >= len(results)  # the footway, every window
    assert right["building"] >= len(results)
    named = {f.name for r in results for f in r.facts if f.kind == "building" and f.name}
    assert len(named) >= 2  # buildings on both sides of (or across) the meridian
    assert all("Dateline Walk" in r.description for r in results)
