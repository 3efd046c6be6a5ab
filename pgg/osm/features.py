"""Feature sets: OSM buildings and paths as parallel arrays in a local ENU frame.

A :class:`FeatureSet` holds F features of one kind. Geometries are shapely
objects in local East-North metres (2D); building footprints are (Multi)Polygons,
paths are LineStrings, or Polygons for ``area=yes`` highways. Every element is
identified by a stable int64 key, ``osm_key(type, id) = id * 4 + code(type)``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

FeatureKind = Literal["building", "path"]
IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
ObjArray = npt.NDArray[np.object_]

_TYPE_CODES: dict[str, int] = {"node": 0, "way": 1, "relation": 2}
_CODE_TYPES: dict[int, str] = {v: k for k, v in _TYPE_CODES.items()}

#: metres per storey when only ``building:levels`` is tagged.
METRES_PER_LEVEL = 3.0

#: The language part of a ``name:<code>`` key kept with a feature: an ISO 639 code,
#: optionally with script / region / transcription subtags (``en``, ``zh-Hans``,
#: ``sr-Latn``, ``de-CH``, ``ja_rm``, ``zh_pinyin``); ``name:etymology`` and other
#: ``name:`` keys that are not languages are dropped.
NAME_LANGUAGE = re.compile(r"[a-z]{2,3}(?:[-_][A-Za-z0-9]{2,8})*")

BUILDING_TAGS = ("name", "ref", "building", "height", "building:levels")
PATH_TAGS = ("name", "ref", "highway", "surface", "width", "lanes", "area", "service",
             "footway", "smoothness", "tracktype", "access", "foot", "bicycle", "oneway",
             "sidewalk", "layer", "bridge", "tunnel")


def osm_key(osm_type: str, osm_id: int) -> int:
    """Stable numeric key of an OSM element: ``id * 4 + {node: 0, way: 1, relation: 2}``."""
    try:
        code = _TYPE_CODES[osm_type]
    except KeyError:
        raise InvalidInput("osm_type", f"must be one of {sorted(_TYPE_CODES)}, "
                           f"got {osm_type!r}") from None
    return int(osm_id) * 4 + code


def decode_key(key: int) -> tuple[str, int]:
    """Inverse of :func:`osm_key`: ``(type, id)``."""
    code = int(key) % 4
    if code not in _CODE_TYPES:
        raise InvalidInput("key", f"{key} is not an OSM key (type code {code})")
    return _CODE_TYPES[code], (int(key) - code) // 4


def key_to_id(key: int) -> str:
    """Key -> element id string such as ``"way/123"``."""
    osm_type, osm_id = decode_key(key)
    return f"{osm_type}/{osm_id}"


def id_to_key(element_id: str) -> int:
    """Element id string such as ``"way/123"`` -> key."""
    osm_type, sep, num = element_id.partition("/")
    if not sep:
        raise InvalidInput("id", f"expected 'type/number', got {element_id!r}")
    try:
        osm_id = int(num)
    except ValueError:
        raise InvalidInput("id", f"expected 'type/number', got {element_id!r}") from None
    return osm_key(osm_type, osm_id)


_NUMBER = re.compile(r"^\s*([-+]?\d+(?:[.,]\d+)?)\s*(m|meters?|metres?|ft|'|)\s*$", re.I)


def parse_length_m(value: str | None) -> float:
    """Parse an OSM length tag ("2.5", "2 m", "8 ft", "3,5") to metres; NaN if unparsable."""
    if value is None:
        return math.nan
    match = _NUMBER.match(value)
    if match is None:
        return math.nan
    number = float(match.group(1).replace(",", "."))
    unit = match.group(2).lower()
    if unit in ("ft", "'"):
        number *= 0.3048
    return number if number >= 0.0 else math.nan


def parse_height_m(tags: Mapping[str, str]) -> float:
    """Building height (m): ``height`` tag, else ``building:levels`` * 3 m, else NaN."""
    height = parse_length_m(tags.get("height"))
    if not math.isnan(height):
        return height
    levels = parse_length_m(tags.get("building:levels"))
    return levels * METRES_PER_LEVEL if not math.isnan(levels) else math.nan


def parse_lanes(value: str | None) -> int:
    """``lanes`` tag -> int (0 when missing or unparsable)."""
    if value is None:
        return 0
    try:
        return max(int(float(value.split(";")[0])), 0)
    except ValueError:
        return 0


def keep_tags(kind: FeatureKind, tags: Mapping[str, str]) -> dict[str, str]:
    """The tags pgg keeps for a feature of ``kind`` (names, address, usage, sizes)."""
    wanted = BUILDING_TAGS if kind == "building" else PATH_TAGS
    kept = {k: v for k, v in tags.items()
            if k in wanted or (k.startswith("name:") and NAME_LANGUAGE.fullmatch(k[5:]))}
    if kind == "building":
        kept.update({k: v for k, v in tags.items() if k.startswith("addr:")})
    return kept


def display_name(tags: Mapping[str, str], languages: Sequence[str] = ()) -> str | None:
    """``name:<language>`` for the first of ``languages`` tagged, else ``name``, else
    ``ref``, else None."""
    for lang in languages:
        if value := tags.get(f"name:{lang}"):
            return value
    return tags.get("name") or tags.get("ref") or None


def check_name_languages(languages: Sequence[str]) -> tuple[str, ...]:
    """``languages`` as a tuple, each an OSM ``name:<code>`` suffix (:data:`NAME_LANGUAGE`).

    Raises:
        InvalidInput: ``name_languages``, naming the first code that is not one.
    """
    field = "name_languages"
    if isinstance(languages, str):
        raise InvalidInput(field, f"expected a sequence of language codes, got {languages!r}")
    out = tuple(languages)
    for lang in out:
        if not (isinstance(lang, str) and NAME_LANGUAGE.fullmatch(lang)):
            raise InvalidInput(field, f"{lang!r} is not a language code of OSM's name:<code> "
                               "keys (such as en, de, zh-Hans, sr-Latn)")
    return out


#: ``addr:country`` codes (ISO 3166-1 alpha-2) whose postal convention writes the
#: house number before the street ("12 Main Street"); elsewhere, and where no
#: country is tagged, the street comes first ("Städtle 32"), as in most of Europe.
NUMBER_FIRST_COUNTRIES = frozenset(
    ("AU", "CA", "FR", "GB", "IE", "IL", "IN", "LU", "MC", "MY", "NZ", "PH", "SG", "US", "ZA"))


def address(tags: Mapping[str, str]) -> str | None:
    """A building's postal address from its ``addr:*`` tags, for buildings with no name.

    ``addr:housename`` where tagged; else ``addr:street`` (or ``addr:place``, a
    hamlet or square without streets) with ``addr:housenumber``, in the order of
    ``addr:country`` (:data:`NUMBER_FIRST_COUNTRIES`). None without a house name or
    a number and its street: a street alone does not say which building.

    Examples: ``{"addr:street": "Städtle", "addr:housenumber": "32"}`` ->
    ``"Städtle 32"``; with ``"addr:country": "US"`` and ``"Main Street"``, ``"12"``
    -> ``"12 Main Street"``.
    """
    def tag(key: str) -> str:
        return " ".join(tags.get(key, "").split())

    if tag("addr:housename"):
        return tag("addr:housename")
    street = tag("addr:street") or tag("addr:place")
    number = tag("addr:housenumber")
    if not (street and number):
        return None
    if tag("addr:country").upper() in NUMBER_FIRST_COUNTRIES:
        return f"{number} {street}"
    return f"{street} {number}"


@dataclass(frozen=True)
class FeatureSet:
    """F features of one kind as parallel arrays.

    Attributes:
        kind: ``"building"`` or ``"path"``.
        keys: int64 (F,) OSM keys (see :func:`osm_key`).
        geoms: object (F,) shapely geometries, local ENU metres (east, north).
        names: F display names (``name``, else ``ref``, else None); in other
            languages where tagged: :meth:`names_in`.
        tags: F dicts of kept tags.
        height_m: float (F,) building height in metres (NaN unknown; NaN for paths).
        usage: F strings: the ``highway`` value of a path, the ``building`` value
            of a building.
        surface: F ``surface`` values or None.
        width_m: float (F,) parsed ``width`` in metres (NaN unknown).
        lanes: int64 (F,) parsed ``lanes`` (0 unknown).
        is_area: bool (F,) True where the geometry is polygonal (all buildings,
            ``area=yes`` highways).
    """

    kind: FeatureKind
    keys: IntArray
    geoms: ObjArray
    names: list[str | None]
    tags: list[dict[str, str]]
    height_m: FloatArray
    usage: list[str]
    surface: list[str | None]
    width_m: FloatArray
    lanes: IntArray
    is_area: BoolArray

    def __post_init__(self) -> None:
        n = len(self.keys)
        arrays: dict[str, tuple[npt.NDArray[np.generic], type]] = {
            "keys": (self.keys, np.int64), "geoms": (self.geoms, np.object_),
            "height_m": (self.height_m, np.float64), "width_m": (self.width_m, np.float64),
            "lanes": (self.lanes, np.int64), "is_area": (self.is_area, np.bool_),
        }
        for name, (arr, dtype) in arrays.items():
            if not isinstance(arr, np.ndarray) or arr.dtype != dtype or arr.shape != (n,):
                got = (arr.shape, arr.dtype) if isinstance(arr, np.ndarray) else type(arr)
                raise InvalidInput(f"{self.kind}s.{name}",
                                   f"expected {np.dtype(dtype)} array of shape ({n},), got {got}")
        for name, seq in (("names", self.names), ("tags", self.tags),
                          ("usage", self.usage), ("surface", self.surface)):
            if len(seq) != n:
                raise InvalidInput(f"{self.kind}s.{name}", f"expected {n} items, got {len(seq)}")

    def __len__(self) -> int:
        return len(self.keys)

    @cached_property
    def addresses(self) -> list[str | None]:
        """F postal addresses (:func:`address`; None for paths and unaddressed buildings)."""
        if self.kind != "building":
            return [None] * len(self)
        return [address(t) for t in self.tags]

    def names_in(self, languages: Sequence[str]) -> list[str | None]:
        """F display names preferring ``languages`` (:func:`display_name`); built once
        per preference (``()``: :attr:`names`)."""
        key = tuple(languages)
        if not key:
            return self.names
        cache: dict[tuple[str, ...], list[str | None]] = self.__dict__.setdefault(
            "_names_in", {})
        if key not in cache:
            cache[key] = [display_name(t, key) for t in self.tags]
        return cache[key]

    @cached_property
    def index_of_key(self) -> dict[int, int]:
        """OSM key -> index into this set (the last one for a repeated key); built once."""
        return {k: i for i, k in enumerate(self.keys.tolist())}

    @property
    def ids(self) -> list[str]:
        """Element id strings, e.g. ``"way/123"``."""
        return [key_to_id(int(k)) for k in self.keys]

    @classmethod
    def from_tags(cls, kind: FeatureKind, keys: Sequence[int] | IntArray,
                  geoms: Sequence[object] | ObjArray,
                  tags: Sequence[Mapping[str, str]]) -> FeatureSet:
        """Build a set, deriving names, heights, usage, widths from the raw tags.

        Args:
            kind: ``"building"`` or ``"path"``.
            keys: F OSM keys.
            geoms: F shapely geometries in local ENU metres.
            tags: F raw tag dicts (filtered with :func:`keep_tags`).
        """
        kept = [keep_tags(kind, t) for t in tags]
        geom_arr = np.empty(len(kept), dtype=object)
        geom_arr[:] = list(geoms)
        usage_key = "building" if kind == "building" else "highway"
        is_area = np.array([getattr(g, "geom_type", "") in ("Polygon", "MultiPolygon")
                            for g in geom_arr], dtype=bool)
        return cls(
            kind=kind,
            keys=np.asarray(keys, dtype=np.int64).reshape(len(kept)),
            geoms=geom_arr,
            names=[display_name(t) for t in kept],
            tags=kept,
            height_m=np.array([parse_height_m(t) if kind == "building" else math.nan
                               for t in kept], dtype=np.float64),
            usage=[t.get(usage_key, "yes") for t in kept],
            surface=[t.get("surface") for t in kept],
            width_m=np.array([parse_length_m(t.get("width")) for t in kept], dtype=np.float64),
            lanes=np.array([parse_lanes(t.get("lanes")) for t in kept], dtype=np.int64),
            is_area=is_area,
        )

    @classmethod
    def empty(cls, kind: FeatureKind) -> FeatureSet:
        """A set with no features."""
        return cls.from_tags(kind, [], [], [])

    def subset(self, index: IntArray | BoolArray) -> FeatureSet:
        """The features at ``index`` (int indices or a bool mask of shape (F,))."""
        given = np.asarray(index)
        idx: IntArray = (np.flatnonzero(given) if given.dtype == np.bool_
                         else given.astype(np.int64, copy=False))
        pick = [int(i) for i in idx]
        return FeatureSet(
            kind=self.kind, keys=self.keys[idx], geoms=self.geoms[idx],
            names=[self.names[i] for i in pick], tags=[self.tags[i] for i in pick],
            height_m=self.height_m[idx], usage=[self.usage[i] for i in pick],
            surface=[self.surface[i] for i in pick], width_m=self.width_m[idx],
            lanes=self.lanes[idx], is_area=self.is_area[idx],
        )
