"""OpenStreetMap data for grounding: loading, features, spatial queries, extracts.

Geometry is 2D (east, north) metres in the map's local ENU frame.
"""

from pgg.osm.bbox import BBox, parse_bbox, validate_bbox
from pgg.osm.features import (
    FeatureKind,
    FeatureSet,
    decode_key,
    id_to_key,
    key_to_id,
    osm_key,
    parse_height_m,
    parse_length_m,
)
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import STAT_KEYS, Candidates, OsmMap

__all__ = [
    "BUNDLED_MAP",
    "STAT_KEYS",
    "BBox",
    "Candidates",
    "FeatureKind",
    "FeatureSet",
    "OsmMap",
    "decode_key",
    "id_to_key",
    "key_to_id",
    "load_map",
    "osm_key",
    "parse_bbox",
    "parse_height_m",
    "parse_length_m",
    "validate_bbox",
]
