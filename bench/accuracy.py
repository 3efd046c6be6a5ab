"""Accuracy benchmark: the paper's Table I for model="paper" and model="default".

Simulates recordings on real OSM maps (:mod:`pgg.sim`), grounds the same windows
with the paper's association filter and with pgg's default one (and the default
with each improvement switched off in turn), and prints JSON and markdown:
buildings and paths F1 / subset accuracy with 95 % bootstrap CIs for the three
comparisons (OSM vs GT, OSM vs Detection, GT vs Detection), person speed RMSE
and car count MAE, the calibration of the paper model against the paper's
figures, and the issue's targets.

A cell whose reference holds no object in any window (a map where no building is
ever in view) measures nothing of its kind: F1 is 1 for two empty sets by
convention (:mod:`pgg.eval.metrics`). Such cells, and the targets on them, are
reported "n/a" (``null`` in the JSON's targets), and every cell says what it rests
on (windows, windows with a reference object, distinct reference and predicted
objects: :func:`pgg.eval.scenario.cell_basis`).

Usage: ``python bench/accuracy.py [--quick] [--json] [--map PATH ...] [--seeds 1,2,3]
[--minutes M] [--no-ablation] [--person-window-speed smoothed|filter]
[--config-json JSON]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from pgg.errors import PggError
from pgg.eval.metrics import Estimate
from pgg.eval.scenario import (
    COMPARISONS,
    RecordingScore,
    has_reference,
    score_recording,
    summarize_scores,
)
from pgg.eval.tables import MISSING, grounding_table, markdown_table
from pgg.grounding.config import IMPROVEMENTS, AssociationConfig
from pgg.grounding.window import GroundingConfig
from pgg.osm import BUNDLED_MAP, load_map
from pgg.sim import simulate
from pgg.sim.config import config_from_json

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MAPS = (BUNDLED_MAP, REPO / "tests" / "data" / "osm" / "krems_centre.osm.gz",
                REPO / "tests" / "data" / "osm" / "andorra_la_vella.osm.pbf")
# Table I of the paper (real data): value and the tolerance the calibration must meet.
PAPER_TABLE = {
    ("buildings", "osm_vs_gt", "f1"): (0.83, 0.04),
    ("buildings", "osm_vs_gt", "subset_accuracy"): (0.56, 0.08),
    ("paths", "osm_vs_gt", "f1"): (0.64, 0.06),
    ("paths", "osm_vs_gt", "subset_accuracy"): (0.40, 0.08),
    ("buildings", "gt_vs_detection", "f1"): (0.92, 0.04),
    ("paths", "gt_vs_detection", "f1"): (0.90, 0.04),
    ("buildings", "osm_vs_detection", "f1"): (0.87, None),
    ("paths", "osm_vs_detection", "f1"): (0.69, None),
}


def model_configs() -> dict[str, AssociationConfig]:
    """paper, default and default with each improvement off."""
    configs = {"paper": AssociationConfig.paper(), "default": AssociationConfig.default()}
    for name in IMPROVEMENTS:
        configs[f"default-no-{name}"] = AssociationConfig.default().ablate(name)
    return configs


def run_one(job: tuple[str, int, float, tuple[str, ...], str | None, str],
            ) -> dict[str, RecordingScore]:
    """Simulate one (map, seed) recording and score it with every named model."""
    map_path, seed, minutes, names, overrides, window_speed = job
    osm_map = load_map(map_path)
    rec = simulate(osm_map, config_from_json(overrides), seed=seed, minutes=minutes)
    configs = model_configs()
    return {name: score_recording(osm_map, rec.windows, rec.truth,
                                  GroundingConfig(association=configs[name],
                                                  person_window_speed=window_speed))
            for name in names}


def _jsonable(table: dict[str, Any]) -> dict[str, Any]:
    """A :func:`summarize_scores` table as JSON: each cell with its basis counts."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key in ("buildings", "paths"):
            out[key] = {cmp: {"f1": cell["f1"].value, "f1_ci": list(cell["f1"].ci),
                              "subset_accuracy": cell["subset_accuracy"].value,
                              "subset_accuracy_ci": list(cell["subset_accuracy"].ci),
                              **table["basis"][key][cmp]}
                        for cmp, cell in value.items()}
        elif key != "basis":
            out[key] = None if isinstance(value, float) and math.isnan(value) else value
    return out


def _scored(table: dict[str, Any], cat: str, cmp: str) -> bool:
    """Whether a cell has reference objects to be scored on (else "n/a")."""
    return has_reference(table["basis"][cat][cmp])


def _f1(table: dict[str, Any], cat: str, cmp: str) -> str:
    return f"{table[cat][cmp]['f1'].value:.3f}" if _scored(table, cat, cmp) else MISSING


def calibration(paper: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper model's cells beside the paper's figures (``within`` None where there
    is no tolerance or the cell has no reference objects)."""
    rows = []
    for (cat, cmp, metric), (target, tol) in PAPER_TABLE.items():
        est: Estimate = paper[cat][cmp][metric]
        scored = _scored(paper, cat, cmp)
        rows.append({"cell": f"{cat}.{cmp}.{metric}", "paper": target, "tolerance": tol,
                     "measured": est.value, "ci": list(est.ci), "scored": scored,
                     "within": None if tol is None or not scored
                     else abs(est.value - target) <= tol})
    return rows


def targets(per_map: dict[str, dict[str, Any]], pooled: dict[str, Any],
            ) -> dict[str, bool | None]:
    """The issue's floors, on every map for association and end to end; None ("n/a")
    where the map has no reference object of the kind (or no person track)."""
    out: dict[str, bool | None] = {}
    for name, tables in per_map.items():
        d, p = tables["default"], tables["paper"]
        for cat, a_floor, e_floor in (("buildings", 0.97, 0.90), ("paths", 0.93, 0.85)):
            assoc = d[cat]["osm_vs_detection"]["f1"].value
            paper_err = 1.0 - p[cat]["osm_vs_detection"]["f1"].value
            scored = _scored(d, cat, "osm_vs_detection")
            out[f"{name}.{cat}.osm_vs_detection_f1>={a_floor}"] = \
                assoc >= a_floor if scored else None
            out[f"{name}.{cat}.half_the_paper_errors"] = \
                (1.0 - assoc) <= 0.5 * paper_err if scored else None
            out[f"{name}.{cat}.osm_vs_gt_f1>={e_floor}"] = \
                d[cat]["osm_vs_gt"]["f1"].value >= e_floor if _scored(d, cat, "osm_vs_gt") \
                else None
    speed = pooled["default"]["speed_rmse_kmh"]
    out["speed_rmse_kmh<=1"] = bool(speed <= 1.0) if pooled["default"]["n_person_tracks"] \
        else None
    return out


def _verdict(value: bool | None) -> str:
    return MISSING if value is None else ("PASS" if value else "FAIL")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--map", action="append", type=Path, help="OSM file (repeatable)")
    p.add_argument("--seeds", default="1,2,3", help="comma-separated simulation seeds")
    p.add_argument("--minutes", type=float, default=3.0, help="minutes per recording")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--quick", action="store_true", help="1 minute, 2 maps, fewer resamples")
    p.add_argument("--no-ablation", action="store_true", help="paper and default only")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--person-window-speed", choices=("smoothed", "filter"),
                   default="smoothed",
                   help="what each window's person facts report (GroundingConfig."
                        "person_window_speed): scored as the online speed")
    p.add_argument("--config-json", default=None,
                   help="scenario overrides, a JSON object of ScenarioConfig fields "
                        "(calibration experiments; the default scenario is the calibrated one)")
    args = p.parse_args(argv)
    args.maps = args.map or list(DEFAULT_MAPS[:2] if args.quick else DEFAULT_MAPS)
    args.seed_list = [int(s) for s in args.seeds.split(",") if s.strip()]
    if args.quick:
        args.minutes = min(args.minutes, 1.0)
    args.resamples = 500 if args.quick else 2000
    return args


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its results."""
    args = parse_args(argv)
    names = ("paper", "default") if args.no_ablation else tuple(model_configs())
    config_from_json(args.config_json)  # fail before starting the workers
    jobs = [(str(m), s, args.minutes, names, args.config_json, args.person_window_speed)
            for m in args.maps for s in args.seed_list]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        futures = [pool.submit(run_one, job) for job in jobs]
        results = []
        for job, future in zip(jobs, futures, strict=True):
            try:
                results.append(future.result())
            except PggError as exc:  # a map the simulator cannot use: say so, no traceback
                pool.shutdown(cancel_futures=True)
                print(f"accuracy: {job[0]} seed {job[1]}: {exc}", file=sys.stderr)
                return 2
    elapsed = time.perf_counter() - t0
    map_names = [Path(m).name for m in args.maps]
    pooled = {n: summarize_scores([r[n] for r in results], n_resamples=args.resamples)
              for n in names}
    per_map: dict[str, dict[str, Any]] = {}
    for i, m in enumerate(map_names):
        mine = [r for r, job in zip(results, jobs, strict=True) if job[0] == str(args.maps[i])]
        per_map[m] = {n: summarize_scores([r[n] for r in mine], n_resamples=args.resamples)
                      for n in ("paper", "default")}
    cal = calibration(pooled["paper"])
    res = {
        "models": {n: _jsonable(pooled[n]) for n in ("paper", "default")},
        "ablation": {n: _jsonable(pooled[n]) for n in names if n.startswith("default-no-")},
        "per_map": {m: {n: _jsonable(t) for n, t in tables.items()}
                    for m, tables in per_map.items()},
        "calibration": cal, "targets": targets(per_map, pooled),
        "maps": map_names, "seeds": args.seed_list, "minutes": args.minutes,
        "scenario_overrides": json.loads(args.config_json) if args.config_json else {},
        "person_window_speed": args.person_window_speed,
        "elapsed_s": round(elapsed, 1),
    }
    print(json.dumps(res, indent=2))
    if not args.json:
        print(report(pooled, per_map, cal, res["targets"], names))
    return 0


def _basis_row(label: list[str], table: dict[str, Any]) -> list[str]:
    """Windows, then per category the windows with an object in view / detected and the
    distinct objects (``18 w, 12 obj``)."""
    b = table["basis"]
    return label + [str(b["buildings"]["osm_vs_gt"]["n_windows"])] + [
        f"{b[c][k]['n_reference_windows']} w, {b[c][k]['n_reference_objects']} obj"
        for c in ("buildings", "paths") for k in ("osm_vs_gt", "osm_vs_detection")]


def report(pooled: dict[str, Any], per_map: dict[str, dict[str, Any]],
           cal: list[dict[str, Any]], tgt: dict[str, bool | None],
           names: tuple[str, ...]) -> str:
    """Markdown: Table I per model, calibration, ablation, per-map, what the cells rest on,
    targets. Cells without reference objects are "n/a"."""
    parts = []
    for n in ("paper", "default"):
        t = pooled[n]
        cells = grounding_table({k: {cmp: t[k][cmp] for cmp in COMPARISONS
                                     if _scored(t, k, cmp)} for k in ("buildings", "paths")})
        parts.append(f"\n### model={n} (all maps)\n\n{cells}\n\n"
                     f"speed RMSE {t['speed_rmse_kmh']:.2f} km/h over "
                     f"{t['n_person_tracks']} person tracks >= 3 s "
                     f"(per sample {t['speed_sample_rmse_kmh']:.2f}); each window's "
                     f"online speed {t['speed_online_rmse_kmh']:.2f} km/h RMS over "
                     f"{t['n_online_speeds']} person facts of tracks >= 3 s old; car count MAE "
                     f"{t['car_count_mae']:.2f} over {t['n_windows']} windows")
    parts.append("\n### calibration: model=paper vs the paper's Table I\n\n" + markdown_table(
        ["cell", "paper", "tolerance", "measured", "95 % CI", "within"],
        [[r["cell"], f"{r['paper']:.2f}", "-" if r["tolerance"] is None
          else f"+-{r['tolerance']:.2f}"]
         + ([f"{r['measured']:.3f}", f"[{r['ci'][0]:.3f}, {r['ci'][1]:.3f}]",
             "-" if r["within"] is None else ("yes" if r["within"] else "NO")]
            if r["scored"] else [MISSING] * 3) for r in cal]))
    rows = []
    for n in names:
        t = pooled[n]
        rows.append([n] + [_f1(t, c, k) for c in ("buildings", "paths")
                           for k in ("osm_vs_detection", "osm_vs_gt")]
                    + [f"{t['speed_rmse_kmh']:.2f}"])
    parts.append("\n### ablation (F1)\n\n" + markdown_table(
        ["model", "bldg assoc", "bldg e2e", "path assoc", "path e2e", "speed RMSE"], rows))
    rows = [[m, n] + [_f1(t[n], c, k) for c in ("buildings", "paths")
                      for k in ("osm_vs_detection", "osm_vs_gt", "gt_vs_detection")]
            for m, t in per_map.items() for n in ("paper", "default")]
    parts.append("\n### per map (F1)\n\n" + markdown_table(
        ["map", "model", "bldg assoc", "bldg e2e", "bldg det", "path assoc", "path e2e",
         "path det"], rows))
    rows = [_basis_row([m], t["default"]) for m, t in per_map.items()]
    rows.append(_basis_row(["all maps"], pooled["default"]))
    parts.append("\n### what the cells rest on\n\n" + markdown_table(
        ["map", "windows", "bldg in view", "bldg detected", "path in view", "path detected"],
        rows) + "\nwindows with such an object (w) and distinct objects (obj): the "
        "reference of the e2e and det cells (in view) and of the assoc cells (the true ids "
        "of the detected objects); a cell without any is n/a.")
    parts.append("\ntargets: " + ", ".join(f"{k} {_verdict(v)}" for k, v in tgt.items()))
    return "\n".join(parts)


if __name__ == "__main__":
    sys.exit(main())
