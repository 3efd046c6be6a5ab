"""Throughput and memory benchmark: pixels -> OSM building beliefs on a real map.

Measures observations per second through projection (``project_pixels``), bearing
intervals, candidate retrieval (``candidate_rows``) and the association update
(``update_batch``) on one core, against a naive per-observation Python loop (shapely
distance to every candidate, dict belief) run on the same observations. Also the
resident memory of the loaded and indexed map (fresh subprocess) and the serialized
size of one track's state. Prints JSON, then a markdown table (unless ``--json``).

Usage: ``python bench/throughput.py [--quick] [--json] [--map PATH]``.
"""

# ruff: noqa: E402  (thread limits must be set before numpy is imported)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported: one core means one BLAS thread

import argparse
import json
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely

from pgg.geo import CameraModel, Rigid, bearing_interval, project_pixels, rpy_to_matrix
from pgg.grounding import (
    AssociationConfig,
    BeliefBatch,
    KalmanState,
    Observations,
    TrackBelief,
    candidate_rows,
    kalman_init,
    kalman_step,
    update_batch,
)
from pgg.osm import BUNDLED_MAP, OsmMap, load_map

FloatArray = npt.NDArray[np.float64]
REPO = Path(__file__).resolve().parents[1]
DEFAULT_MAP = REPO.parent / "shared" / "data" / "osm" / "liechtenstein-2022-07-24.osm.pbf"
# Rectified stereo pair (stereo depth is computed on rectified images: no distortion).
W_PX, H_PX, HFOV_DEG, BASELINE_M = 2448, 2048, 70.0, 0.46
FX_PX = 0.5 * W_PX / math.tan(math.radians(0.5 * HFOV_DEG))
CAMERA = CameraModel(W_PX, H_PX, FX_PX, FX_PX, 0.5 * W_PX, 0.5 * H_PX,
                     stereo_baseline_m=BASELINE_M)
BODY_FROM_CAMERA = Rigid.from_quaternion((0.3, 0.0, 1.2))
SIGMA_POS_M, SIGMA_YAW_RAD, SIGMA_DISP_PX = 0.3, math.radians(1.0), 0.5
TARGET_HEIGHT_M, DT_S, SPEED_MPS = 2.0, 0.5, 1.2


@dataclass(frozen=True)
class Workload:
    """N observations of T tracks (``k`` each, contiguous); inputs to the timed path."""

    track: npt.NDArray[np.int64]  # (N,) track index
    t_s: FloatArray  # (N,) s
    r_wb: FloatArray  # (N, 3, 3) noisy ENU-from-body attitude
    body_enu: FloatArray  # (N, 3) noisy body position, m
    pixels: FloatArray  # (N, 2) px
    depth_m: FloatArray  # (N,) noisy optical z, m
    bbox: FloatArray  # (N, 4) xyxy px
    true_key: npt.NDArray[np.int64]  # (T,) OSM key of each track's building


def pin_one_core() -> int:
    """Pin this process to its first allowed CPU; return that CPU."""
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def _candidate_tracks(osm_map: OsmMap, rng: np.random.Generator, n: int, k: int,
                      ) -> tuple[npt.NDArray[np.int64], FloatArray, FloatArray, FloatArray,
                                 npt.NDArray[np.bool_]]:
    """Draw ``n`` candidate tracks; return building, body xy (n, k, 2), yaw, facade, valid."""
    geoms = osm_map.buildings.geoms
    b = rng.integers(0, len(geoms), n)
    ring = shapely.get_exterior_ring(shapely.get_geometry(geoms[b], 0))
    p0 = shapely.get_coordinates(shapely.line_interpolate_point(ring, rng.random(n),
                                                                normalized=True))
    out = p0 - shapely.get_coordinates(shapely.centroid(geoms[b]))
    theta = np.arctan2(out[:, 1], out[:, 0]) + rng.uniform(-1.0, 1.0, n)
    start = p0 + rng.uniform(10.0, 55.0, n)[:, None] * np.column_stack([np.cos(theta),
                                                                         np.sin(theta)])
    heading = rng.uniform(-math.pi, math.pi, n)
    steps = np.arange(k) * DT_S * SPEED_MPS
    pos = start[:, None, :] + steps[None, :, None] * np.stack([np.cos(heading),
                                                               np.sin(heading)], -1)[:, None]
    flat, poly = pos.reshape(-1, 2), np.repeat(geoms[b], k)
    pts = shapely.points(flat)
    dist = shapely.distance(pts, poly)
    facade = shapely.get_coordinates(shapely.shortest_line(pts, poly)).reshape(-1, 2, 2)[:, 1]
    inside = np.zeros(len(flat), bool)
    inside[shapely.STRtree(geoms).query(pts, predicate="intersects")[0]] = True
    vec = facade - flat
    az = np.arctan2(vec[:, 1], vec[:, 0])
    hit, _ = osm_map.first_hit("building", flat, az, np.hypot(vec[:, 0], vec[:, 1]) + 0.5)
    ok = (dist >= 8.0) & (dist <= 60.0) & ~inside & (hit == np.repeat(b, k))
    return b, flat, az, facade, ok.reshape(n, k).all(axis=1)


def make_workload(osm_map: OsmMap, n_obs: int, k: int, seed: int) -> Workload:
    """Tracks looking at random buildings from 8-60 m with line of sight (not timed)."""
    rng = np.random.default_rng(seed)
    n_tracks = max(1, math.ceil(n_obs / k))
    b_l, xy_l, az_l, fac_l, got = [], [], [], [], 0
    while got < n_tracks:
        b, xy, az, fac, ok = _candidate_tracks(osm_map, rng, 2 * (n_tracks - got) + 64, k)
        keep = np.flatnonzero(ok)[: n_tracks - got]
        obs_keep = (keep[:, None] * k + np.arange(k)).reshape(-1)
        b_l.append(b[keep])
        xy_l.append(xy[obs_keep])
        az_l.append(az[obs_keep])
        fac_l.append(fac[obs_keep])
        got += len(keep)
    b, xy = np.concatenate(b_l), np.concatenate(xy_l)
    az, facade = np.concatenate(az_l), np.concatenate(fac_l)
    n = len(xy)
    yaw = az + rng.uniform(-math.radians(20.0), math.radians(20.0), n)
    r_wb = rpy_to_matrix(rng.normal(0.0, 0.02, n), rng.normal(0.0, 0.02, n), yaw)
    r_wc = r_wb @ BODY_FROM_CAMERA.rotation
    body = np.column_stack([xy, np.zeros(n)])
    cam = body + r_wb @ BODY_FROM_CAMERA.translation
    target = np.column_stack([facade, np.full(n, TARGET_HEIGHT_M)])
    p_cam = np.einsum("nji,nj->ni", r_wc, target - cam)  # R_wc^T (target - cam)
    z = p_cam[:, 2]
    uv = CAMERA.project(p_cam) + rng.normal(0.0, 1.0, (n, 2))
    sigma_z = z**2 * SIGMA_DISP_PX / (FX_PX * BASELINE_M)
    depth = np.maximum(z + rng.normal(0.0, 1.0, n) * sigma_z, 0.5)
    half = np.maximum(FX_PX * 0.75 / z, 8.0)
    bbox = np.column_stack([uv[:, 0] - half, uv[:, 1] - 1.5 * half,
                            uv[:, 0] + half, uv[:, 1] + 1.5 * half])
    noisy_rwb = rpy_to_matrix(rng.normal(0.0, 0.02, n), rng.normal(0.0, 0.02, n),
                              yaw + rng.normal(0.0, SIGMA_YAW_RAD, n))
    noisy_body = body + np.column_stack([rng.normal(0.0, SIGMA_POS_M, (n, 2)), np.zeros(n)])
    track = np.repeat(np.arange(n_tracks, dtype=np.int64), k)
    t_s = rng.uniform(0.0, 1e4, n_tracks)[track] + np.tile(np.arange(k) * DT_S, n_tracks)
    return Workload(track, t_s, noisy_rwb, noisy_body, uv, depth, bbox,
                    osm_map.buildings.keys[b])


def run_vectorized(osm_map: OsmMap, wl: Workload, config: AssociationConfig,
                   ) -> tuple[dict[str, float], BeliefBatch]:
    """The timed path for one config; return stage seconds and the updated batch."""
    n_tracks = len(wl.true_key)
    empty = BeliefBatch.pack([TrackBelief.new(config)] * n_tracks, config)
    t0 = time.perf_counter()
    proj = project_pixels(osm_map.frame, CAMERA, BODY_FROM_CAMERA, wl.r_wb, wl.body_enu,
                          wl.pixels, wl.depth_m, depth_source="stereo",
                          sigma_pos_m=SIGMA_POS_M, sigma_yaw_rad=SIGMA_YAW_RAD,
                          sigma_disp_px=SIGMA_DISP_PX)
    t1 = time.perf_counter()
    az = bearing_interval(CAMERA, BODY_FROM_CAMERA, wl.r_wb, wl.bbox) if config.visibility \
        else None
    t2 = time.perf_counter()
    extra = config.mahalanobis or config.visibility
    obs = Observations(wl.track, wl.t_s, proj.point_enu[:, :2],
                       proj.cov_enu[:, :2, :2] if extra else None,
                       proj.camera_enu[:, :2] if extra else None,
                       None if az is None else az[:, 0], None if az is None else az[:, 1])
    rows = candidate_rows(osm_map, "building", obs, config)
    t3 = time.perf_counter()
    batch = update_batch(empty, obs, rows, config)
    t4 = time.perf_counter()
    return {"project_s": t1 - t0, "bearing_s": t2 - t1, "candidates_s": t3 - t2,
            "update_s": t4 - t3, "total_s": t4 - t0, "rows": float(len(rows))}, batch


def _head(wl: Workload, n: int) -> Workload:
    """The first ``n`` observations (whole tracks) of a workload."""
    t = int(wl.track[min(n, len(wl.track)) - 1]) + 1
    return Workload(wl.track[:n], wl.t_s[:n], wl.r_wb[:n], wl.body_enu[:n], wl.pixels[:n],
                    wl.depth_m[:n], wl.bbox[:n], wl.true_key[:t])


def accuracy(batch: BeliefBatch, true_key: npt.NDArray[np.int64]) -> float:
    """Fraction of tracks whose argmax (not null) is the true building."""
    sizes = np.diff(batch.offsets)
    first = np.minimum(batch.offsets[:-1], max(len(batch.keys) - 1, 0))
    if not len(batch.keys):
        return 0.0
    ok = (sizes > 0) & (batch.keys[first] == true_key)
    if batch.has_null:
        ok &= batch.log_belief[first] > batch.null_log_belief
    return float(ok.mean())


def run_naive(osm_map: OsmMap, wl: Workload, n_obs: int, config: AssociationConfig,
              ) -> tuple[float, float]:
    """Per-observation Python loop (paper Gaussian, dict belief); (obs/s, accuracy)."""
    geoms, keys = osm_map.buildings.geoms, osm_map.buildings.keys
    tree = shapely.STRtree(geoms)
    r_bc, t_bc = BODY_FROM_CAMERA.rotation, BODY_FROM_CAMERA.translation
    inv2s2, radius = 0.5 / config.sigma_m**2, config.radius_m
    l_out = math.exp(-radius * radius * inv2s2)
    beliefs: dict[int, tuple[dict[int, float], float]] = {}
    t0 = time.perf_counter()
    for i in range(n_obs):
        r_wb = wl.r_wb[i]
        u, v = wl.pixels[i]
        z = wl.depth_m[i]
        ray = np.array([(u - CAMERA.cx_px) / CAMERA.fx_px, (v - CAMERA.cy_px) / CAMERA.fy_px,
                        1.0])
        p = wl.body_enu[i] + r_wb @ t_bc + (r_wb @ r_bc) @ (z * ray)
        pt = shapely.Point(p[0], p[1])
        like: dict[int, float] = {}
        for j in tree.query(pt, predicate="dwithin", distance=radius):
            d = pt.distance(geoms[j])
            like[int(keys[j])] = math.exp(-d * d * inv2s2)
        belief, floor = beliefs.get(int(wl.track[i]), ({}, 1.0))
        new = {key: b * like.get(key, l_out) for key, b in belief.items()}
        for key, lk in like.items():
            if key not in new:
                new[key] = floor * lk
        floor *= l_out
        total = sum(new.values()) or 1.0
        beliefs[int(wl.track[i])] = ({kk: b / total for kk, b in new.items()}, floor / total)
    elapsed = time.perf_counter() - t0
    hits = [bool(b) and max(b, key=b.__getitem__) == int(wl.true_key[t])
            for t, (b, _) in beliefs.items()]
    return n_obs / elapsed, float(np.mean(hits)) if hits else 0.0


def run_per_call(osm_map: OsmMap, wl: Workload, n_obs: int, config: AssociationConfig,
                 ) -> float:
    """The same pgg pipeline called once per observation (no batching); obs/s."""
    beliefs: dict[int, TrackBelief] = {}
    t0 = time.perf_counter()
    for i in range(n_obs):
        proj = project_pixels(osm_map.frame, CAMERA, BODY_FROM_CAMERA, wl.r_wb[i:i + 1],
                              wl.body_enu[i:i + 1], wl.pixels[i:i + 1], wl.depth_m[i:i + 1],
                              depth_source="stereo", sigma_pos_m=SIGMA_POS_M,
                              sigma_yaw_rad=SIGMA_YAW_RAD, sigma_disp_px=SIGMA_DISP_PX)
        obs = Observations(np.zeros(1, np.int64), wl.t_s[i:i + 1], proj.point_enu[:, :2])
        rows = candidate_rows(osm_map, "building", obs, config)
        track = int(wl.track[i])
        prior = BeliefBatch.pack([beliefs.get(track, TrackBelief.new(config))], config)
        beliefs[track] = update_batch(prior, obs, rows, config).unpack()[0]
    return n_obs / (time.perf_counter() - t0)


_RSS_SCRIPT = """
import json, resource, sys, psutil
import numpy as np
from pgg.osm import load_map
proc = psutil.Process()
before = proc.memory_info().rss
m = load_map(sys.argv[1])
pts = np.zeros((1, 2))
m.candidates("building", pts, 50.0)
m.first_hit("building", pts, np.zeros(1), 50.0)
m.angular_extent("building", np.zeros(1, np.int64), pts + 100.0)
print(json.dumps({"before": before, "after": proc.memory_info().rss,
                  "peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def measure_rss(map_path: Path) -> dict[str, float]:
    """RSS (MB) of a fresh interpreter before and after loading + querying the map."""
    out = subprocess.run([sys.executable, "-c", _RSS_SCRIPT, str(map_path)], check=True,
                         capture_output=True, text=True, env=os.environ.copy()).stdout
    got = json.loads(out.strip().splitlines()[-1])
    mb = 1024.0 * 1024.0
    return {"python_baseline_rss_mb": got["before"] / mb, "map_rss_mb": got["after"] / mb,
            "map_delta_rss_mb": (got["after"] - got["before"]) / mb,
            "map_peak_rss_mb": got["peak_kb"] / 1024.0}


def state_sizes(batch: BeliefBatch, proj_xy: FloatArray, wl: Workload, k: int,
                ) -> dict[str, int]:
    """Serialized size of the largest track's belief plus its Kalman state."""
    t = int(np.argmax(np.diff(batch.offsets)))
    lo, hi = int(batch.offsets[t]), int(batch.offsets[t + 1])
    belief = TrackBelief(batch.keys[lo:hi].copy(), batch.log_belief[lo:hi].copy(),
                         float(batch.null_log_belief[t]) if batch.has_null else None,
                         float(batch.floor[t]), int(batch.n_updates[t]),
                         float(batch.last_t_s[t]), int(batch.version[t]))
    idx = np.flatnonzero(wl.track == t)
    ks: KalmanState = kalman_init(float(wl.t_s[idx[0]]), proj_xy[idx[0]])
    for i in idx[1:]:
        ks = kalman_step(ks, float(wl.t_s[i]), proj_xy[i])
    a, kb = len(belief.to_bytes()), len(ks.to_bytes())
    return {"association": a, "kalman": kb, "total": a + kb, "top_k_entries": hi - lo,
            "association_json": len(json.dumps(belief.to_dict())),
            "kalman_json": len(json.dumps(ks.to_dict()))}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """Command-line options (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--map", type=Path, default=DEFAULT_MAP)
    p.add_argument("--observations", type=int, default=200_000)
    p.add_argument("--obs-per-track", type=int, default=10)
    p.add_argument("--naive-observations", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--quick", action="store_true", help="20k observations, best of 2")
    args = p.parse_args(argv)
    if args.quick:
        args.observations = min(args.observations, 20_000)
        args.naive_observations = min(args.naive_observations, 500)
        args.repeats = min(args.repeats, 2)
    return args


def table(res: dict[str, Any]) -> str:
    """Markdown summary of a result object."""
    lines = ["| path | project s | bearing s | candidates s | update s | total s | obs/s "
             "| x naive | argmax ok |", "|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['model']} | {r['project_s']:.3f} | {r['bearing_s']:.3f} | "
                     f"{r['candidates_s']:.3f} | {r['update_s']:.3f} | {r['total_s']:.3f} | "
                     f"{r['obs_per_s']:,.0f} | {res['speedup_vs_naive'][r['model']]:.1f} | "
                     f"{r['argmax_accuracy']:.3f} |")
    lines.append(f"| naive loop (paper) | | | | | | {res['naive_obs_per_s']:,.0f} | 1 | "
                 f"{res['naive_argmax_accuracy']:.3f} |")
    lines.append(f"| pgg called per observation (paper) | | | | | | "
                 f"{res['per_call_obs_per_s']:,.0f} | "
                 f"{res['per_call_obs_per_s'] / res['naive_obs_per_s']:.2f} | |")
    s = res["state_bytes"]
    lines += ["", f"map: {res['map']} ({res['n_buildings']} buildings), "
              f"{res['observations']} obs, {res['tracks']} tracks, cpu {res['cpu']}",
              f"memory: {res['map_rss_mb']:.0f} MB RSS loaded + indexed (python + imports "
              f"{res['python_baseline_rss_mb']:.0f} MB, peak {res['map_peak_rss_mb']:.0f} MB)",
              f"state: association {s['association']} B + kalman {s['kalman']} B = "
              f"{s['total']} B",
              *([f"note: {res['map_note']}"] if res["map_note"] else []),
              "targets: " + ", ".join(f"{k} {'PASS' if v else 'FAIL'}"
                                      for k, v in res["targets"].items())]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the results."""
    args = parse_args(argv)
    cpu = pin_one_core()
    note = None
    map_path: Path = args.map
    if not map_path.is_file():
        note = f"{map_path} not found; fell back to the bundled {BUNDLED_MAP.name}"
        map_path = BUNDLED_MAP
    rss = measure_rss(map_path)  # first: a child's peak RSS counts the parent's at fork
    osm_map = load_map(map_path)
    k = args.obs_per_track
    wl = make_workload(osm_map, args.observations, k, args.seed)
    n = len(wl.track)
    rows: list[dict[str, Any]] = []
    batches: dict[str, BeliefBatch] = {}
    for name, config in (("paper", AssociationConfig.paper()),
                         ("default", AssociationConfig.default()),
                         ("default-no-visibility",
                          AssociationConfig.default().ablate("visibility"))):
        run_vectorized(osm_map, _head(wl, 100 * k), config)  # warm-up, not reported
        runs = [run_vectorized(osm_map, wl, config) for _ in range(max(1, args.repeats))]
        stages, batch = min(runs, key=lambda r: r[0]["total_s"])
        batches[name] = batch
        dominant = max(("project_s", "bearing_s", "candidates_s", "update_s"),
                       key=stages.__getitem__)
        rows.append({"model": name, **{s: round(v, 5) for s, v in stages.items()},
                     "candidate_rows": int(stages["rows"]), "obs_per_s": n / stages["total_s"],
                     "dominant_stage": dominant,
                     "argmax_accuracy": accuracy(batch, wl.true_key)})
        del rows[-1]["rows"]
    n_naive = min(n, max(k, args.naive_observations // k * k))
    naive_rate, naive_acc = run_naive(osm_map, wl, n_naive, AssociationConfig.paper())
    per_call_rate = run_per_call(osm_map, wl, max(1, n_naive // 4), AssociationConfig.paper())
    proj = project_pixels(osm_map.frame, CAMERA, BODY_FROM_CAMERA, wl.r_wb, wl.body_enu,
                          wl.pixels, wl.depth_m, depth_source="stereo",
                          sigma_pos_m=SIGMA_POS_M, sigma_yaw_rad=SIGMA_YAW_RAD)
    sizes = state_sizes(batches["default"], proj.point_enu[:, :2], wl, k)
    by_model = {r["model"]: r for r in rows}
    res: dict[str, Any] = {
        "map": str(map_path), "map_note": note, "n_buildings": len(osm_map.buildings),
        "observations": n, "obs_per_track": k, "tracks": len(wl.true_key), "cpu": cpu,
        "repeats": args.repeats, "rows": rows, "naive_observations": n_naive,
        "naive_obs_per_s": naive_rate, "naive_argmax_accuracy": naive_acc,
        "speedup_vs_naive": {m: r["obs_per_s"] / naive_rate for m, r in by_model.items()},
        "per_call_obs_per_s": per_call_rate,
        "speedup_vs_per_call": {m: r["obs_per_s"] / per_call_rate
                                for m, r in by_model.items()},
        **rss, "state_bytes": sizes,
    }
    res["targets"] = {
        "paper_100k_obs_per_s": by_model["paper"]["obs_per_s"] >= 1e5,
        "default_100k_obs_per_s": by_model["default"]["obs_per_s"] >= 1e5,
        "default_no_visibility_100k_obs_per_s":
            by_model["default-no-visibility"]["obs_per_s"] >= 1e5,
        "paper_speedup_over_10x": res["speedup_vs_naive"]["paper"] > 10.0,
        "default_speedup_over_10x": res["speedup_vs_naive"]["default"] > 10.0,
        "map_rss_le_300mb": rss["map_rss_mb"] <= 300.0,
        "state_le_2kb": sizes["total"] <= 2048,
        "paper_accuracy_gt_0.8": by_model["paper"]["argmax_accuracy"] > 0.8,
    }
    print(json.dumps(res, indent=2))
    if not args.json:
        print()
        print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
