"""Perception throughput without learned weights: StereoSGBM depth and OpenCV HOG persons.

SGBM (``pgg.perception.compute_disparity``) runs on the real Aloe pair at its
full 1282x1110 and resized (INTER_AREA) to 640x480, with the search range
scaled by the width (224 -> 112 px), with and without the left-right check,
in the single-threaded ``sgbm`` and the multi-threaded ``sgbm_3way`` modes;
the Aloe accuracy (median |error|, > 2 px fraction, coverage vs the ground
truth) is printed beside each full-resolution row. OpenCV's default HOG people
detector runs on vtest.avi frames at 640x480 and native 768x576 (falls back to
the Aloe left image if the video is absent). Prints JSON, then a markdown
table (unless ``--json``). ``--threads N`` sets OpenCV's thread count (default:
OpenCV's own choice, all cores). CPU only: OpenCV's SGBM / HOG have no CUDA
path in opencv-python-headless.

Usage: ``python bench/perception.py [--quick] [--json] [--threads N]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from pgg.perception import StereoConfig, compute_disparity

REPO = Path(__file__).resolve().parents[1]
ALOE = REPO / "tests" / "data" / "stereo" / "aloe"
VIDEO = REPO.parent / "shared" / "data" / "video" / "vtest.avi"
FULL_DISPARITIES = 224  # covers Aloe's largest ground-truth disparity (211 px)

UInt8Array = npt.NDArray[np.uint8]


def timed(fn: Callable[[], object], repeats: int, min_s: float) -> float:
    """Best-of-``repeats`` seconds per call; each repeat loops until ``min_s`` has passed."""
    fn()  # warm-up: first-call allocations
    best = float("inf")
    for _ in range(repeats):
        n, t0 = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= min_s:
                break
        best = min(best, elapsed / n)
    return best


def imread(path: Path, flags: int = cv2.IMREAD_COLOR) -> npt.NDArray[Any]:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise SystemExit(f"cannot read {path}")
    return np.asarray(image)


def aloe_score(left: UInt8Array, right: UInt8Array, cfg: StereoConfig) -> dict[str, float]:
    """Median |error| px, fraction > 2 px and coverage against Aloe's ground truth."""
    gt = imread(ALOE / "aloeGT.png", cv2.IMREAD_UNCHANGED).astype(np.float32)
    disp, valid = compute_disparity(left, right, cfg)
    known = gt > 0
    scored = valid & known
    err = np.abs(disp[scored] - gt[scored])
    return {"median_abs_err_px": round(float(np.median(err)), 3),
            "frac_gt_2px": round(float(np.mean(err > 2.0)), 4),
            "coverage": round(float(scored.sum() / known.sum()), 4)}


def bench_sgbm(repeats: int, min_s: float) -> list[dict[str, Any]]:
    left = imread(ALOE / "aloeL.jpg")
    right = imread(ALOE / "aloeR.jpg")
    full_w = left.shape[1]
    sizes = {"640x480": (640, 480), f"{full_w}x{left.shape[0]} (full)": None}
    rows = []
    for label, size in sizes.items():
        if size is None:
            lft, rgt, ndisp = left, right, FULL_DISPARITIES
        else:
            lft = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
            rgt = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
            ndisp = round(FULL_DISPARITIES * size[0] / full_w / 16.0) * 16
        for mode in ("sgbm", "sgbm_3way"):
            for lr in (1.0, None):
                cfg = StereoConfig(num_disparities=ndisp, block_size=5, lr_max_diff_px=lr,
                                   mode=mode)
                sec = timed(lambda c=cfg, a=lft, b=rgt: compute_disparity(a, b, c),  # type: ignore[misc]
                            repeats, min_s)
                row: dict[str, Any] = {"what": "sgbm", "size": label, "mode": mode,
                                       "num_disparities": ndisp, "lr_check": lr is not None,
                                       "fps": round(1.0 / sec, 2), "ms": round(1e3 * sec, 1)}
                if size is None:
                    row.update(aloe_score(lft, rgt, cfg))
                rows.append(row)
    return rows


def hog_frame() -> tuple[UInt8Array, str]:
    if VIDEO.exists():
        cap = cv2.VideoCapture(str(VIDEO))
        try:
            cap.set(cv2.CAP_PROP_POS_FRAMES, 100)
            ok, frame = cap.read()
        finally:
            cap.release()
        if ok:
            return np.asarray(frame, dtype=np.uint8), "vtest.avi frame 100"
    return imread(ALOE / "aloeL.jpg"), "aloeL.jpg (vtest.avi absent)"


def bench_hog(repeats: int, min_s: float) -> list[dict[str, Any]]:
    hog = cv2.HOGDescriptor()
    hog.setSVMDetector(np.asarray(cv2.HOGDescriptor.getDefaultPeopleDetector(),
                                 dtype=np.float32))
    frame, source = hog_frame()
    native = f"{frame.shape[1]}x{frame.shape[0]} (full)"
    rows = []
    small = np.asarray(cv2.resize(frame, (640, 480), interpolation=cv2.INTER_AREA),
                       dtype=np.uint8)
    for label, img in (("640x480", small), (native, frame)):
        def run(image: UInt8Array = img) -> int:
            boxes, _weights = hog.detectMultiScale(image, winStride=(8, 8), padding=(8, 8),
                                                   scale=1.05)
            return len(boxes)
        sec = timed(run, repeats, min_s)
        detections = run()
        rows.append({"what": "hog_people", "size": label, "source": source,
                     "detections": detections, "fps": round(1.0 / sec, 2),
                     "ms": round(1e3 * sec, 1)})
    return rows


def table(res: dict[str, Any]) -> str:
    lines = ["| what | size | mode | LR check | frames/s | ms | median err px | >2 px | coverage |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(
            f"| {r['what']} | {r['size']} | {r.get('mode', '-')} | "
            f"{'yes' if r.get('lr_check') else ('no' if 'lr_check' in r else '-')} | "
            f"{r['fps']} | {r['ms']} | {r.get('median_abs_err_px', '-')} | "
            f"{r.get('frac_gt_2px', '-')} | {r.get('coverage', '-')} |")
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--min-seconds", type=float, default=1.0, help="per repeat")
    p.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--quick", action="store_true", help="one repeat of >= 0.2 s")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    repeats, min_s = (1, 0.2) if args.quick else (args.repeats, args.min_seconds)
    res: dict[str, Any] = {"opencv": cv2.__version__, "cv2_threads": cv2.getNumThreads(),
                           "rows": bench_sgbm(repeats, min_s) + bench_hog(repeats, min_s)}
    print(json.dumps(res, indent=2))
    if not args.json:
        print()
        print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
