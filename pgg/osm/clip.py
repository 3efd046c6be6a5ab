"""Write an OSM extract: every way and relation touching a bbox, with all their nodes."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import osmium
import shapely

from pgg.errors import InvalidInput
from pgg.osm.bbox import BBox, validate_bbox

OUT_SUFFIXES = (".osm", ".osm.gz", ".osm.bz2", ".osm.pbf", ".pbf")
#: relation types copied into an extract; routes, boundaries and other collections
#: are left out because their members span whole regions (and pgg does not use them).
AREA_RELATIONS = frozenset({"multipolygon", "building"})


def _east_max(bbox: BBox) -> float:
    """The box's ``max_lon``, past 180 (by a turn) where it crosses the antimeridian."""
    return bbox[2] if bbox[0] <= bbox[2] else bbox[2] + 360.0


def _node_lon(lon: float, bbox: BBox) -> float:
    """``lon`` on the box's side of a crossing: a turn on where it lies west of min_lon
    (left as is for a box that does not cross, whose tests it then fails as before)."""
    return lon + 360.0 if lon < bbox[0] else lon


def _way_touches(coords: list[tuple[float, float]], bbox: BBox, box: shapely.Polygon) -> bool:
    """Whether a way's (lon, lat) ``coords`` touch ``bbox`` (``box``: it as a polygon from
    ``min_lon`` to :func:`_east_max`). The way's longitudes are made continuous where it
    crosses 180 and tried at whole turns from there, so neither the way nor the box
    needs to lie on one side of the antimeridian."""
    xy = np.asarray(coords, dtype=np.float64)
    lon = np.unwrap(xy[:, 0], period=360.0)
    east = _east_max(bbox)
    for turn in (0.0, 360.0, -360.0):
        x = lon + turn if turn else lon
        if x.max() < bbox[0] or x.min() > east or xy[:, 1].max() < bbox[1] \
                or xy[:, 1].min() > bbox[3]:
            continue
        inside = (x >= bbox[0]) & (x <= east) & (xy[:, 1] >= bbox[1]) & (xy[:, 1] <= bbox[3])
        if inside.any():
            return True
        # a long edge crossing the box with no node inside it
        if len(xy) >= 2 and shapely.intersects(shapely.LineString(np.column_stack([x, xy[:, 1]])),
                                               box):
            return True
    return False


def _partial_path(out: Path) -> Path:
    """A hidden sibling of ``out`` with its format's suffix (osmium reads the format
    from the name), where the extract is written before it replaces ``out``."""
    suffix = next(s for s in sorted(OUT_SUFFIXES, key=len, reverse=True)
                  if out.name.lower().endswith(s))
    return out.with_name(f".{out.name}.part-{os.getpid()}{suffix}")


def clip_file(src: str | Path, bbox: Sequence[float], out: str | Path, *,
              overwrite: bool = True,
              check: Callable[[Path, dict[str, int]], None] | None = None) -> dict[str, int]:
    """Write the ways and relations of ``src`` that touch ``bbox`` to ``out``.

    Ways count when a node lies in the box or an edge crosses it; area relations
    (``type=multipolygon``/``building``) when a member node or way does; route,
    boundary and other collection relations are not copied. All nodes of written
    ways (and the member ways of written relations, with their nodes) are added,
    so every geometry is complete and ``out`` re-loads with :func:`pgg.osm.load_map`. Tagged nodes
    inside the box are kept too. Coordinates are WGS84 degrees (lon, lat).

    Args:
        src: an OSM file (PBF or XML).
        bbox: ``(min_lon, min_lat, max_lon, max_lat)`` degrees (``min_lon`` above
            ``max_lon``: across the antimeridian).
        out: ``.osm``, ``.osm.gz``, ``.osm.bz2`` or ``.osm.pbf`` path.
        overwrite: replace ``out`` if it exists.
        check: called with the written extract (not yet at ``out``) and the counts;
            an error it raises leaves ``out`` as it was.

    The extract is written beside ``out`` and renamed onto it when complete, so an
    error or an interrupt never leaves a partial ``out``.

    Returns:
        Counts of directly selected ``nodes``, ``ways`` and ``relations``.

    Raises:
        InvalidInput: ``bbox`` for a bad box; ``map`` for an unreadable source;
            ``out`` for an unsupported output name, ``out`` that is ``src``, an
            existing ``out`` without ``overwrite``, or a folder that cannot be written.
    """
    box_t = validate_bbox(bbox)
    src_p, out_p = Path(src), Path(out)
    if not src_p.is_file():
        raise InvalidInput("map", f"{src_p} is a directory, not a map file" if src_p.is_dir()
                           else f"no such file: {src_p}")
    if not out_p.name.lower().endswith(OUT_SUFFIXES):
        raise InvalidInput("out", f"unsupported output {out_p.name!r}; expected one of "
                           f"{', '.join(OUT_SUFFIXES)}")
    if out_p.exists() and (out_p.is_dir() or src_p.samefile(out_p)):
        raise InvalidInput("out", f"{out_p} is " + ("a directory" if out_p.is_dir()
                           else "the source map; clipping onto it would destroy it"))
    if out_p.exists() and not overwrite:
        raise InvalidInput("out", f"{out_p} exists")
    if not out_p.parent.is_dir():
        raise InvalidInput("out", f"no such directory: {out_p.parent}")
    partial = _partial_path(out_p)
    try:
        counts = _clip_into(src_p, box_t, partial)
        if check is not None:
            check(partial, counts)
        os.replace(partial, out_p)
    except OSError as exc:
        raise InvalidInput("out", f"cannot write {out_p}: {exc.strerror or exc}") from exc
    finally:
        partial.unlink(missing_ok=True)
    return counts


def _clip_into(src_p: Path, box_t: BBox, out_p: Path) -> dict[str, int]:
    east = _east_max(box_t)
    box = shapely.box(box_t[0], box_t[1], east, box_t[3])
    counts = {"nodes": 0, "ways": 0, "relations": 0}
    way_ids: set[int] = set()
    node_ids: set[int] = set()
    try:
        with osmium.BackReferenceWriter(str(out_p), ref_src=str(src_p),
                                        overwrite=True) as writer:
            for obj in osmium.FileProcessor(str(src_p)).with_locations():
                if isinstance(obj, osmium.osm.Node):
                    loc = obj.location
                    if loc.valid() and box_t[0] <= _node_lon(loc.lon, box_t) <= east \
                            and box_t[1] <= loc.lat <= box_t[3]:
                        node_ids.add(obj.id)
                        if len(obj.tags):
                            writer.add_node(obj)
                            counts["nodes"] += 1
                elif isinstance(obj, osmium.osm.Way):
                    coords = [(n.location.lon, n.location.lat) for n in obj.nodes
                              if n.location.valid()]
                    if coords and _way_touches(coords, box_t, box):
                        writer.add_way(obj)
                        way_ids.add(obj.id)
                        counts["ways"] += 1
                elif isinstance(obj, osmium.osm.Relation) \
                        and obj.tags.get("type") in AREA_RELATIONS \
                        and any((m.type == "w" and m.ref in way_ids)
                                or (m.type == "n" and m.ref in node_ids) for m in obj.members):
                    writer.add_relation(obj)
                    counts["relations"] += 1
    except (RuntimeError, OSError) as exc:
        raise InvalidInput("map", f"cannot clip {src_p.name}: {exc}") from exc
    return counts
