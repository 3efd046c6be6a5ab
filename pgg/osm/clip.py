"""Write an OSM extract: every way and relation touching a bbox, with all their nodes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import osmium
import shapely

from pgg.errors import InvalidInput
from pgg.osm.bbox import BBox, bbox_centre, lon_span, unwrap_lon, validate_bbox

OUT_SUFFIXES = (".osm", ".osm.gz", ".osm.bz2", ".osm.pbf", ".pbf")
#: relation types copied into an extract; routes, boundaries and other collections
#: are left out because their members span whole regions (and pgg does not use them).
AREA_RELATIONS = frozenset({"multipolygon", "building"})


def _unwrapped(bbox: BBox) -> tuple[BBox, float]:
    """``bbox`` in longitudes that run on from its centre, and where they start.

    Longitudes within half a turn of the box's centre keep no jump there: a box
    across the antimeridian gets a ``max_lon`` past 180 (``west`` is where
    :func:`_lon` starts its turn).
    """
    west = bbox_centre(bbox)[1] - 180.0
    lo = _lon(bbox[0], west)
    return (lo, bbox[1], lo + lon_span(bbox[0], bbox[2]), bbox[3]), west


def _lon(lon: float, west: float) -> float:
    return west + (lon - west) % 360.0


def _way_touches(coords: list[tuple[float, float]], bbox: BBox, box: shapely.Polygon,
                 west: float) -> bool:
    """Whether a way's (lon, lat) ``coords`` touch ``bbox`` (both unwrapped, :func:`_unwrapped`)."""
    xy = np.asarray(coords, dtype=np.float64)
    xy[:, 0] = unwrap_lon(xy[:, 0], west)
    inside = ((xy[:, 0] >= bbox[0]) & (xy[:, 0] <= bbox[2])
              & (xy[:, 1] >= bbox[1]) & (xy[:, 1] <= bbox[3]))
    if inside.any():
        return True
    if len(xy) < 2:
        return False
    if (xy[:, 0].max() < bbox[0] or xy[:, 0].min() > bbox[2]
            or xy[:, 1].max() < bbox[1] or xy[:, 1].min() > bbox[3]):
        return False
    # a long edge crossing the box with no node inside it
    return bool(shapely.intersects(shapely.LineString(xy), box))


def clip_file(src: str | Path, bbox: Sequence[float], out: str | Path, *,
              overwrite: bool = True) -> dict[str, int]:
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

    Returns:
        Counts of directly selected ``nodes``, ``ways`` and ``relations``.

    Raises:
        InvalidInput: ``bbox`` for a bad box; ``map`` for an unreadable source;
            ``out`` for an unsupported output name.
    """
    # In degrees east of min_lon, so that a box across the antimeridian is one interval.
    box_t, west = _unwrapped(validate_bbox(bbox))
    src_p, out_p = Path(src), Path(out)
    if not src_p.is_file():
        raise InvalidInput("map", f"no such file: {src_p}")
    if not out_p.name.lower().endswith(OUT_SUFFIXES):
        raise InvalidInput("out", f"unsupported output {out_p.name!r}; expected one of "
                           f"{', '.join(OUT_SUFFIXES)}")
    box = shapely.box(*box_t)
    counts = {"nodes": 0, "ways": 0, "relations": 0}
    way_ids: set[int] = set()
    node_ids: set[int] = set()
    try:
        with osmium.BackReferenceWriter(str(out_p), ref_src=str(src_p),
                                        overwrite=overwrite) as writer:
            for obj in osmium.FileProcessor(str(src_p)).with_locations():
                if isinstance(obj, osmium.osm.Node):
                    loc = obj.location
                    if loc.valid() and box_t[0] <= _lon(loc.lon, west) <= box_t[2] \
                            and box_t[1] <= loc.lat <= box_t[3]:
                        node_ids.add(obj.id)
                        if len(obj.tags):
                            writer.add_node(obj)
                            counts["nodes"] += 1
                elif isinstance(obj, osmium.osm.Way):
                    coords = [(n.location.lon, n.location.lat) for n in obj.nodes
                              if n.location.valid()]
                    if coords and _way_touches(coords, box_t, box, west):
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
