"""Tracking benchmark: pgg's ByteTrack against peer ByteTracks on real MOT15 data.

Runs every tracker on the same real detections (``tests/data/mot``: TUD-Campus and
TUD-Stadtmitte, Faster R-CNN detections and MOTChallenge ground truth) and scores
them with py-motmetrics (IoU 0.5): MOTA, IDF1, ID switches and the tracker's own
time per frame (update calls only, best of ``--repeat`` runs; the bench pins itself
and the peer subprocesses to one CPU core and one BLAS/OpenMP thread). Peers (supervision 0.26.1,
trackers, cjm-byte-track) depend on ``opencv-python``, which clashes with pgg's
``opencv-python-headless``, so they run in their own virtual environment
(``--peer-python``) in a subprocess that prints its tracks as JSON; a peer that
is not installed there is reported as unavailable.

Rows are scored on the boxes each tracker reports: pgg, supervision and trackers
report the detection boxes they gave ids; cjm-byte-track reports its Kalman
boxes (``STrack.tlbr``), which smooths localisation and moves MOTA on its own
(column ``boxes``).

Usage: ``python bench/tracking.py [--json] [--peer-python /tmp/peer-venv/bin/python]
[--frame-rate 25] [--repeat 10] [--cpu N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from pgg.tracking import ByteTrackConfig, TrackerState, read_mot, update

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "mot"
SEQUENCES = ("TUD-Campus", "TUD-Stadtmitte")
PEERS = ("supervision", "trackers", "cjm-byte-track")
#: What each tracker's output rows hold: the detection boxes it gave ids, or its
#: own Kalman estimate.
BOXES = {"pgg": "detection", "supervision": "detection", "trackers": "detection",
         "cjm-byte-track": "kalman"}
#: One thread for every numeric library, in the peer subprocess too.
ONE_THREAD = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                     "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")}

#: Runs in the peer venv: argv = peer, detection file, frame rate, repeats. Prints
#: {"rows": [[frame, id, x1, y1, x2, y2], ...], "ms_per_frame": ..., "version": ...}.
PEER_SCRIPT = r'''
import json, sys, time
import numpy as np
peer, path, fps, repeat = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
d = np.loadtxt(path, delimiter=",", ndmin=2)
n = int(d[:, 0].max())
frames = []
for k in range(1, n + 1):
    r = d[d[:, 0] == k]
    frames.append((np.c_[r[:, 2:4], r[:, 2:4] + r[:, 4:6]], r[:, 6].copy()))
if peer == "supervision":
    import supervision as sv
    from importlib.metadata import version
    ver = version("supervision")
    def make():
        t = sv.ByteTrack(frame_rate=int(fps))
        def step(b, s):
            out = t.update_with_detections(sv.Detections(
                xyxy=b.reshape(-1, 4), confidence=s, class_id=np.zeros(len(s), int)))
            return out.xyxy, out.tracker_id
        return step
elif peer == "trackers":
    import supervision as sv
    from trackers import ByteTrackTracker
    from importlib.metadata import version
    ver = version("trackers")
    def make():
        t = ByteTrackTracker(frame_rate=fps)
        def step(b, s):
            out = t.update(sv.Detections(
                xyxy=b.reshape(-1, 4), confidence=s, class_id=np.zeros(len(s), int)))
            return out.xyxy, out.tracker_id
        return step
elif peer == "cjm-byte-track":
    from cjm_byte_track.byte_tracker import BYTETracker
    from importlib.metadata import version
    ver = version("cjm-byte-track")
    def make():
        t = BYTETracker(frame_rate=int(fps))
        def step(b, s):
            tr = t.update(np.c_[b.reshape(-1, 4), s], (1, 1), (1, 1))
            boxes = np.array([x.tlbr for x in tr]).reshape(-1, 4)
            return boxes, np.array([x.track_id for x in tr], int)
        return step
else:
    raise SystemExit(f"unknown peer {peer}")
best = float("inf")
for _ in range(repeat):
    step, rows, spent = make(), [], 0.0
    for k, (b, s) in enumerate(frames, start=1):
        t0 = time.perf_counter()
        boxes, ids = step(b, s)
        spent += time.perf_counter() - t0
        for box, i in zip(boxes, ids):
            if i is not None and int(i) >= 0:
                rows.append([k, int(i), *map(float, box)])
    best = min(best, spent)
print(json.dumps({"rows": rows, "ms_per_frame": 1e3 * best / n, "version": ver}))
'''


def _mm() -> Any:
    """py-motmetrics with the NumPy-2 shim it needs (it calls the removed ``np.asfarray``)."""
    if not hasattr(np, "asfarray"):
        np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)  # type: ignore[attr-defined]
    import motmetrics

    return motmetrics


def score(seq: str, rows: np.ndarray) -> dict[str, float]:
    """MOTA, IDF1, ID switches of tracker rows ``(R, 6) [frame, id, x1, y1, x2, y2]``."""
    mm = _mm()
    gt = read_mot(DATA / f"{seq}-gt.txt")
    acc = mm.MOTAccumulator(auto_id=True)
    for k, sl in enumerate(gt.frame_slices(), start=1):
        hyp = rows[rows[:, 0] == k]
        gb, hb = gt.boxes[sl], hyp[:, 2:6]
        dist = mm.distances.iou_matrix(np.c_[gb[:, :2], gb[:, 2:] - gb[:, :2]],
                                       np.c_[hb[:, :2], hb[:, 2:] - hb[:, :2]], max_iou=0.5)
        acc.update(gt.ids[sl], hyp[:, 1].astype(int), dist)
    s = mm.metrics.create().compute(acc, metrics=["mota", "idf1", "num_switches"]).iloc[0]
    return {"mota": float(s["mota"]), "idf1": float(s["idf1"]),
            "id_switches": int(s["num_switches"])}


def run_pgg(seq: str, frame_rate: float, repeat: int) -> dict[str, Any]:
    """pgg's ByteTrack on one sequence: rows and best-of-``repeat`` ms per frame."""
    det = read_mot(DATA / f"{seq}-det.txt")
    cfg = ByteTrackConfig(frame_rate=frame_rate)
    frames = [(det.boxes[sl], det.scores[sl]) for sl in det.frame_slices()]
    best, rows = float("inf"), np.empty((0, 6))
    for _ in range(repeat):
        state, out, spent = TrackerState.empty(), [], 0.0
        for k, (b, s) in enumerate(frames, start=1):
            t0 = time.perf_counter()
            state, ids = update(state, b, s, k / frame_rate, cfg)
            spent += time.perf_counter() - t0
            ok = ids >= 0
            out.append(np.c_[np.full(ok.sum(), k), ids[ok], b[ok]])
        best, rows = min(best, spent), np.concatenate(out)
    return {"rows": rows, "ms_per_frame": 1e3 * best / len(frames), "version": "pgg"}


def run_peer(peer: str, seq: str, python: str, frame_rate: float, repeat: int
             ) -> dict[str, Any]:
    """One peer on one sequence in the peer venv; ``{"error": ...}`` if unavailable."""
    try:
        proc = subprocess.run(
            [python, "-c", PEER_SCRIPT, peer, str(DATA / f"{seq}-det.txt"), str(frame_rate),
             str(repeat)], capture_output=True, text=True, timeout=600, check=False,
            env={**os.environ, **ONE_THREAD})
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip()
                else f"exit {proc.returncode}"}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["rows"] = np.asarray(out["rows"], dtype=np.float64).reshape(-1, 6)
    return dict(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print only the JSON")
    ap.add_argument("--peer-python", default="/tmp/peer-venv/bin/python",
                    help="python of the venv holding the peer trackers")
    ap.add_argument("--frame-rate", type=float, default=25.0, help="MOT15 TUD: 25 fps")
    ap.add_argument("--repeat", type=int, default=10, help="timing: best of this many runs")
    ap.add_argument("--cpu", type=int, default=None,
                    help="CPU core to pin to (default: the first this process may use)")
    args = ap.parse_args(argv)
    # one core for pgg and the peers alike (the affinity is inherited by subprocesses)
    cpu = args.cpu if args.cpu is not None else min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})

    results: list[dict[str, Any]] = []
    for seq in SEQUENCES:
        runs = {"pgg": run_pgg(seq, args.frame_rate, args.repeat)}
        for peer in PEERS:
            runs[peer] = run_peer(peer, seq, args.peer_python, args.frame_rate, args.repeat)
        for name, r in runs.items():
            row: dict[str, Any] = {"sequence": seq, "tracker": name, "boxes": BOXES[name]}
            if "error" in r:
                row["unavailable"] = r["error"]
            else:
                row.update(score(seq, r["rows"]), ms_per_frame=round(r["ms_per_frame"], 3),
                           version=r["version"])
            results.append(row)
    verdict = []
    for seq in SEQUENCES:
        pgg = next(r for r in results if r["sequence"] == seq and r["tracker"] == "pgg")
        for r in results:
            if r["sequence"] == seq and r["tracker"] != "pgg" and "mota" in r:
                verdict.append({"sequence": seq, "peer": r["tracker"],
                                "mota_ok": pgg["mota"] >= r["mota"],
                                "idf1_ok": pgg["idf1"] >= r["idf1"],
                                "not_slower": pgg["ms_per_frame"] <= r["ms_per_frame"]})
    report = {"frame_rate": args.frame_rate, "iou": 0.5, "cpu": cpu, "results": results,
              "pgg_vs_peers": verdict}
    print(json.dumps(report, indent=2))
    if not args.json:
        print("\n| sequence | tracker | boxes | MOTA | IDF1 | ID sw. | ms/frame |")
        print("|---|---|---|---|---|---|---|")
        for r in results:
            if "mota" in r:
                name = r["tracker"] if r["tracker"] == "pgg" else f"{r['tracker']} {r['version']}"
                print(f"| {r['sequence']} | {name} | {r['boxes']} | {r['mota']:.3f} | "
                      f"{r['idf1']:.3f} | {r['id_switches']} | {r['ms_per_frame']:.3f} |")
            else:
                print(f"| {r['sequence']} | {r['tracker']} | | unavailable: {r['unavailable']} "
                      "| | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
