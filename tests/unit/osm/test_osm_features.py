"""OSM keys, tag parsing and FeatureSet shape checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from pgg.errors import InvalidInput
from pgg.osm import FeatureSet, decode_key, id_to_key, key_to_id, osm_key, parse_length_m
from pgg.osm.features import parse_height_m, parse_lanes


@pytest.mark.parametrize(("osm_type", "osm_id", "key"), [
    ("node", 5, 20), ("way", 123, 493), ("relation", 7, 30), ("way", -3, -11),
])
def test_osm_key_round_trip(osm_type: str, osm_id: int, key: int) -> None:
    assert osm_key(osm_type, osm_id) == key
    assert decode_key(key) == (osm_type, osm_id)
    assert key_to_id(key) == f"{osm_type}/{osm_id}"
    assert id_to_key(f"{osm_type}/{osm_id}") == key


@pytest.mark.parametrize("bad", ["way123", "area/5", "way/x"])
def test_bad_ids(bad: str) -> None:
    with pytest.raises(InvalidInput):
        id_to_key(bad)


@pytest.mark.parametrize(("text", "metres"), [
    ("2.5", 2.5), ("2 m", 2.0), ("3,5", 3.5), ("10ft", 3.048), ("4 metres", 4.0),
    ("wide", math.nan), (None, math.nan), ("-1", math.nan),
])
def test_parse_length(text: str | None, metres: float) -> None:
    got = parse_length_m(text)
    assert (math.isnan(got) and math.isnan(metres)) or got == pytest.approx(metres)


@pytest.mark.parametrize(("tags", "height"), [
    ({"height": "12"}, 12.0), ({"building:levels": "4"}, 12.0),
    ({"height": "7 m", "building:levels": "4"}, 7.0), ({}, math.nan),
])
def test_parse_height(tags: dict[str, str], height: float) -> None:
    got = parse_height_m(tags)
    assert (math.isnan(got) and math.isnan(height)) or got == pytest.approx(height)


@pytest.mark.parametrize(("text", "lanes"), [("2", 2), ("2;3", 2), (None, 0), ("x", 0)])
def test_parse_lanes(text: str | None, lanes: int) -> None:
    assert parse_lanes(text) == lanes


def test_feature_set_derives_columns_and_checks_shapes() -> None:
    fs = FeatureSet.from_tags("building", [osm_key("way", 1)], [shapely.box(0, 0, 1, 1)],
                              [{"building": "house", "ref": "B1", "addr:street": "X",
                                "roof:shape": "flat"}])
    assert fs.names == ["B1"] and fs.usage == ["house"] and fs.ids == ["way/1"]
    assert fs.tags == [{"building": "house", "ref": "B1", "addr:street": "X"}]
    assert bool(fs.is_area[0])
    with pytest.raises(InvalidInput, match=r"height_m.*shape \(1,\)"):
        FeatureSet(kind="building", keys=fs.keys, geoms=fs.geoms, names=fs.names,
                   tags=fs.tags, height_m=np.zeros(2), usage=fs.usage, surface=fs.surface,
                   width_m=fs.width_m, lanes=fs.lanes, is_area=fs.is_area)
    assert len(fs.subset(np.array([False]))) == 0
    assert len(FeatureSet.empty("path")) == 0


def test_index_of_key_is_last_index_per_key() -> None:
    pt = shapely.Point(0, 0).buffer(1.0)
    fs = FeatureSet.from_tags("building", [9, 5, 9], [pt, pt, pt], [{}, {}, {}])
    assert fs.index_of_key == {9: 2, 5: 1}
    assert fs.index_of_key is fs.index_of_key  # built once
