"""``pgg demo``: ground a short walk on the bundled Vaduz map and print the facts.

The walk (:mod:`pgg.sim.walk`) is rendered into the same windows a robot sends;
each is grounded with the chosen association model, and the demo prints the
robot's baseline description beside the grounded one, then the recording's
RTS-smoothed speeds and how the matches compare with the walk's ground truth.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from pgg.augment.template import template_description
from pgg.grounding.config import config_by_name
from pgg.grounding.window import GroundingConfig, RecordingState, finalize, ground_window
from pgg.osm.features import key_to_id
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.sim.walk import WalkConfig, walk_windows


def add_demo_command(subparsers: Any) -> None:
    """Register ``pgg demo``."""
    parser = subparsers.add_parser("demo", help="ground a short walk on the bundled map")
    parser.add_argument("--map", default=str(BUNDLED_MAP), help="OSM file (default: bundled "
                        "Vaduz centre extract)")
    parser.add_argument("--model", default="default",
                        help="association model: paper, default, default-no-<improvement>")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--windows", type=int, default=8, help="3 s windows to walk")
    parser.add_argument("--json", action="store_true", help="print JSON lines only")
    parser.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo; returns the exit code."""
    osm_map = load_map(args.map)
    config = GroundingConfig(association=config_by_name(args.model))
    windows, truth = walk_windows(osm_map, WalkConfig(seed=args.seed, n_windows=args.windows))
    state = RecordingState()
    hits = total = 0
    for window, in_view in zip(windows, truth.building_keys, strict=True):
        result, state = ground_window(osm_map, window, state, config)
        text = template_description(result.facts, result.counts)
        matched = {f.osm_id for f in result.facts if f.kind == "building" and f.osm_id}
        truth_ids = {key_to_id(k) for k in in_view}
        hits += len(matched & truth_ids)
        total += len(truth_ids)
        if args.json:
            print(json.dumps({"window_id": window.window_id, "grounded": text,
                              "facts": [f.model_dump(exclude_none=True) for f in result.facts],
                              "counts": result.counts}))
        else:
            print(f"[{window.window_id}] {len(result.facts)} facts")
            print(f"  baseline: {window.description}")
            print(f"  grounded: {text}")
    speeds = finalize(state, config)
    if not args.json:
        for fact in speeds:
            print(f"{fact.track_id}: {fact.speed_kmh:.1f} +- {fact.speed_sigma_kmh:.1f} km/h "
                  f"(RTS-smoothed; true {truth.person_speed_kmh:.1f} km/h)")
        print(f"buildings in view matched to their OSM element: {hits}/{total} "
              f"(model={args.model}, map={args.map})")
    return 0
