"""Postal addresses of buildings (``addr:*`` tags), what a description calls an unnamed one."""

from __future__ import annotations

import gzip
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from pgg.osm import load_map
from pgg.osm.features import FeatureSet, address, osm_key

DATA = Path(__file__).resolve().parents[2] / "data" / "osm"
NUREMBERG = DATA / "nuremberg_laufamholzstrasse.osm.gz"


@pytest.mark.parametrize(("tags", "expected"), [
    ({"addr:street": "Städtle", "addr:housenumber": "32"}, "Städtle 32"),
    ({"addr:street": "Main Street", "addr:housenumber": "12", "addr:country": "US"},
     "12 Main Street"),
    ({"addr:street": "rue de la Paix", "addr:housenumber": "5", "addr:country": "fr"},
     "5 rue de la Paix"),  # the country code in any case
    ({"addr:street": "Laufamholzstraße", "addr:housenumber": "2a", "addr:country": "DE"},
     "Laufamholzstraße 2a"),
    ({"addr:place": "Malbun", "addr:housenumber": "7"}, "Malbun 7"),  # no streets there
    ({"addr:housename": "Haus Gutenberg", "addr:street": "X", "addr:housenumber": "1"},
     "Haus Gutenberg"),
    ({"addr:street": "  Äulestrasse ", "addr:housenumber": " 5  "}, "Äulestrasse 5"),
    ({"addr:street": "Städtle"}, None),  # a street alone names no building
    ({"addr:housenumber": "32"}, None),
    ({"addr:street": " ", "addr:housenumber": "32"}, None),
    ({"addr:city": "Vaduz", "addr:postcode": "9490"}, None),
    ({}, None),
])
def test_address(tags: dict[str, str], expected: str | None) -> None:
    assert address(tags) == expected


def test_paths_have_no_address() -> None:
    paths = FeatureSet.from_tags("path", [1], [None], [{"highway": "footway",
                                                        "addr:street": "A",
                                                        "addr:housenumber": "1"}])
    assert paths.addresses == [None]


def _raw_building_addresses() -> dict[int, str]:
    """Street and number of every building way in the raw file, read with ElementTree."""
    root = ET.fromstring(gzip.decompress(NUREMBERG.read_bytes()))
    out: dict[int, str] = {}
    for way in root.iter("way"):
        tags = {t.get("k"): t.get("v") for t in way.iter("tag")}
        if "building" in tags and "name" not in tags and tags.get("addr:housenumber"):
            out[int(way.get("id", "0"))] = f"{tags['addr:street']} {tags['addr:housenumber']}"
    return out


def test_the_addresses_of_a_map_without_names() -> None:
    raw = _raw_building_addresses()
    assert len(raw) == 5  # a suburb whose buildings carry no name (the source's README)
    buildings = load_map(NUREMBERG).buildings
    assert not any(buildings.names)
    got = {k: a for k, a in zip(buildings.keys.tolist(), buildings.addresses, strict=True) if a}
    assert got == {osm_key("way", i): a for i, a in raw.items()}
