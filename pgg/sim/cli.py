"""``pgg simulate``: write a simulated recording (windows + truth) for a map."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from pgg.osm.load import load_map
from pgg.sim.config import config_from_json
from pgg.sim.recording import write_recording
from pgg.sim.scenario import simulate


def add_simulate_command(subparsers: Any) -> None:
    """Register ``pgg simulate``."""
    parser = subparsers.add_parser(
        "simulate", help="simulate a robot recording on an OSM map (windows + truth)")
    parser.add_argument("--map", required=True, help="OSM file (.osm, .osm.gz, .osm.pbf, "
                        ".geojson)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--minutes", type=float, default=1.0, help="recording length, minutes")
    parser.add_argument("-o", "--out", required=True, help="output directory")
    parser.add_argument("--recording-id", default=None, help="default sim-<seed>")
    parser.add_argument("--config-json", default=None,
                        help='ScenarioConfig overrides as a JSON object, e.g. '
                             '\'{"gnss_bias_sigma_m": 2.0}\'')
    parser.set_defaults(func=run_simulate)


def run_simulate(args: argparse.Namespace) -> int:
    """Run ``pgg simulate``; returns the exit code."""
    cfg = config_from_json(args.config_json)
    osm_map = load_map(args.map)
    start = time.perf_counter()
    rec = simulate(osm_map, cfg, seed=args.seed, minutes=args.minutes,
                   recording_id=args.recording_id)
    out = write_recording(rec, args.out)
    n_det = sum(len(f.detections) for w in rec.windows for f in w.frames)
    print(f"{len(rec.windows)} windows, {n_det} detections -> {out} "
          f"({time.perf_counter() - start:.1f} s)", file=sys.stderr)
    return 0
