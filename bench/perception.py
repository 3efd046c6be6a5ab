"""Perception throughput without learned weights: StereoSGBM depth and OpenCV HOG persons.

SGBM (``pgg.perception.compute_disparity``) runs on the real Aloe pair at its
full 1282x1110 and resized (INTER_AREA) to 640x480, with the search range
scaled by the width (224 -> 112 px), with and without the left-right check,
in the single-threaded ``sgbm`` and the multi-threaded ``sgbm_3way`` modes;
the Aloe accuracy (median |error|, > 2 px fraction, coverage vs the ground
truth) is printed beside each full-resolution row.

``pgg.perception.hog.HogPeopleDetector`` (OpenCV's default HOG people detector
plus pgg's score map and NMS) runs on a vtest.avi frame (the repo's
``tests/data/video/vtest`` clip; the Aloe left image if that is absent) at
640x480, at its native 768x576 and upscaled (INTER_CUBIC) to the rig's
2448x2048, each with the default ``max_width_px=640`` downscale and at full
resolution (``max_width_px=None``). ``colour_embedding`` (the weight-free re-ID
fallback) is timed per 10 person boxes at 768x576 and 2448x2048. The ONNX
runner rows come from ``bench/onnx_runner.py`` (``onnx_rows()``: providers
``auto``, so CUDA on a GPU machine).

Prints JSON, then a markdown table (unless ``--json``). ``--threads N`` sets
OpenCV's thread count (default: OpenCV's own choice, all cores). CPU only:
OpenCV's SGBM / HOG have no CUDA path in opencv-python-headless.

Usage: ``python bench/perception.py [--quick] [--json] [--threads N]``.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

# bench/onnx_runner.py gives the ONNX rows and the timing loop; this script runs
# with bench/ on sys.path, so it is imported by module name.
from onnx_runner import onnx_rows, timed

from pgg.perception import StereoConfig, compute_disparity
from pgg.perception.hog import HogConfig, HogPeopleDetector
from pgg.perception.reid import colour_embedding

REPO = Path(__file__).resolve().parents[1]
ALOE = REPO / "tests" / "data" / "stereo" / "aloe"
VTEST_FRAME = REPO / "tests" / "data" / "video" / "vtest" / "frame_0020.jpg"
RIG_SIZE = (2448, 2048)  # the robot rig's full camera resolution (w, h)
FULL_DISPARITIES = 224  # covers Aloe's largest ground-truth disparity (211 px)

UInt8Array = npt.NDArray[np.uint8]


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
    if VTEST_FRAME.exists():
        return imread(VTEST_FRAME), "vtest frame_0020.jpg"
    return imread(ALOE / "aloeL.jpg"), "aloeL.jpg (vtest clip absent)"


def _sizes(frame: UInt8Array) -> dict[str, UInt8Array]:
    def resized(size: tuple[int, int], interp: int) -> UInt8Array:
        return np.asarray(cv2.resize(frame, size, interpolation=interp), dtype=np.uint8)
    native = f"{frame.shape[1]}x{frame.shape[0]} (native)"
    return {"640x480": resized((640, 480), cv2.INTER_AREA), native: frame,
            f"{RIG_SIZE[0]}x{RIG_SIZE[1]} (rig, upscaled)": resized(RIG_SIZE, cv2.INTER_CUBIC)}


def bench_hog(repeats: int, min_s: float) -> list[dict[str, Any]]:
    frame, source = hog_frame()
    detectors = {"max_width_px=640": HogPeopleDetector(),
                 "full-res": HogPeopleDetector(HogConfig(max_width_px=None))}
    rows = []
    for label, img in _sizes(frame).items():
        for mode, det in detectors.items():
            if mode == "full-res" and img.shape[1] <= 640:
                continue  # identical to the default: nothing is downscaled
            sec = timed(lambda d=det, i=img: d.detect(i), repeats, min_s)  # type: ignore[misc]
            rows.append({"what": "hog_people", "size": label, "mode": mode, "source": source,
                         "detections": len(det.detect(img)[0]), "fps": round(1.0 / sec, 2),
                         "ms": round(1e3 * sec, 1)})
    return rows


def bench_colour_embedding(repeats: int, min_s: float) -> list[dict[str, Any]]:
    """Colour re-ID embedding of 10 person-sized boxes (35 x 100 px at 768 wide, scaled)."""
    frame, source = hog_frame()
    rows = []
    for label, img in _sizes(frame).items():
        if label == "640x480":
            continue
        k = img.shape[1] / frame.shape[1]
        x0 = np.linspace(40.0, frame.shape[1] - 80.0, 10)
        boxes = np.column_stack([x0, np.full(10, 150.0), x0 + 35.0, np.full(10, 250.0)]) * k
        sec = timed(lambda i=img, b=boxes: colour_embedding(i, b), repeats, min_s)  # type: ignore[misc]
        rows.append({"what": "colour_embedding", "size": label, "mode": "10 boxes",
                     "source": source, "box_px": f"{35 * k:.0f}x{100 * k:.0f}",
                     "fps": round(1.0 / sec, 2), "ms": round(1e3 * sec, 2)})
    return rows


def bench_onnx(repeats: int, min_s: float, quick: bool) -> list[dict[str, Any]]:
    """Rows of bench/onnx_runner.py's onnx_rows(), passing the options it accepts."""
    offered = {"repeats": repeats, "min_s": min_s, "min_seconds": min_s, "quick": quick}
    accepted = inspect.signature(onnx_rows).parameters
    rows: list[dict[str, Any]] = list(onnx_rows(**{k: v for k, v in offered.items()
                                                    if k in accepted}))
    return rows


def table(res: dict[str, Any]) -> str:
    lines = ["| what | size | mode | LR check | frames/s | ms | median err px | >2 px | coverage "
             "| detections |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        if "net" in r:  # an ONNX runner row
            lines.append(
                f"| onnx {r['net']} ({r['stage']}) | {r.get('input', '-')} | "
                f"{'+'.join(p.replace('ExecutionProvider', '') for p in r.get('providers', []))}"
                f"{' io-binding' if r.get('io_binding') else ''} | - | {r.get('per_s', '-')} | "
                f"{r.get('ms', '-')} | - | - | - | - |")
            continue
        lines.append(
            f"| {r.get('what', '-')} | {r.get('size', '-')} | {r.get('mode', '-')} | "
            f"{'yes' if r.get('lr_check') else ('no' if 'lr_check' in r else '-')} | "
            f"{r.get('fps', '-')} | {r.get('ms', '-')} | {r.get('median_abs_err_px', '-')} | "
            f"{r.get('frac_gt_2px', '-')} | {r.get('coverage', '-')} | "
            f"{r.get('detections', '-')} |")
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
                           "rows": (bench_sgbm(repeats, min_s) + bench_hog(repeats, min_s)
                                    + bench_colour_embedding(repeats, min_s)
                                    + bench_onnx(repeats, min_s, args.quick))}
    print(json.dumps(res, indent=2))
    if not args.json:
        print()
        print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
