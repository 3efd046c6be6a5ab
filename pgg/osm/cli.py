"""``pgg map`` commands: ``map info FILE [--json]`` and ``map clip FILE --bbox ... -o OUT``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pgg.errors import InvalidInput, PggError
from pgg.osm.bbox import parse_bbox
from pgg.osm.clip import clip_file
from pgg.osm.load import load_map


def _print_info(summary: dict[str, Any]) -> None:
    print(f"source:           {summary['source']}")
    origin = summary["origin"]
    print(f"frame origin:     lat {origin['lat_deg']:.6f}, lon {origin['lon_deg']:.6f}")
    print(f"buildings:        {summary['buildings']} ({summary['named_buildings']} named)")
    print(f"paths:            {summary['paths']} ({summary['path_areas']} areas)")
    for title, key in (("paths by usage", "paths_by_usage"), ("surfaces", "surfaces"),
                       ("repairs/skips", "stats")):
        items = summary[key]
        print(f"{title}:" + ("" if items else " none"))
        for name, count in items.items():
            print(f"  {name:<28} {count}")


def _info(args: argparse.Namespace) -> int:
    try:
        summary = load_map(args.file).summary()
    except PggError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary, indent=2, ensure_ascii=False))
    else:
        _print_info(summary)
    return 0


def _clip(args: argparse.Namespace) -> int:
    summary: dict[str, Any] = {}

    def check(extract: Path, counts: dict[str, int]) -> None:
        # refused before it replaces the output: an empty extract is no map
        if not counts["ways"] and not counts["relations"]:
            raise InvalidInput("bbox", f"no way or area of {Path(args.file).name} touches "
                               f"{args.bbox}; is the box (min_lon,min_lat,max_lon,max_lat) "
                               "on this map?")
        try:
            summary.update(load_map(extract).summary())
        except InvalidInput as exc:
            raise InvalidInput("bbox", f"the extract of {args.bbox} is no map: "
                               f"{exc.message}") from exc

    try:
        counts = clip_file(args.file, parse_bbox(args.bbox), args.output, check=check)
    except PggError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return 2
    print(f"wrote {args.output}: {counts['ways']} ways, {counts['relations']} relations "
          f"selected; {summary['buildings']} buildings, {summary['paths']} paths")
    return 0


def add_map_commands(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``map info`` and ``map clip`` to a top-level ``pgg`` parser's subparsers.

    Each leaf command sets ``func(args) -> int`` (the exit code: 0 ok, 2 bad input).
    """
    map_parser = subparsers.add_parser("map", help="inspect and clip OSM maps")
    map_sub = map_parser.add_subparsers(dest="map_command", required=True)
    info = map_sub.add_parser("info", help="count buildings, paths, surfaces and repairs")
    info.add_argument("file", help="OSM (.osm, .osm.gz, .osm.bz2, .osm.pbf) or GeoJSON file")
    info.add_argument("--json", action="store_true", help="print the counts as JSON")
    info.set_defaults(func=_info)
    clip = map_sub.add_parser("clip", help="write the ways/relations touching a bbox")
    clip.add_argument("file", help="source OSM file (.osm.pbf or OSM XML)")
    clip.add_argument("--bbox", required=True, metavar="MIN_LON,MIN_LAT,MAX_LON,MAX_LAT",
                      help="WGS84 degrees")
    clip.add_argument("-o", "--output", required=True,
                      help="output .osm, .osm.gz, .osm.bz2 or .osm.pbf")
    clip.set_defaults(func=_clip)
