"""ONNX runner throughput: a conv stereo-like net at 640x480 and a re-ID net at batch 16.

Both nets are exported here (torch.onnx.export, random weights, opset of the
TorchScript exporter) with the model contracts' exact signatures, then run
through :class:`pgg.perception.runners.OnnxRunner` with ``providers="auto"``,
so on a machine with the CUDA build of onnxruntime the same script measures
CUDA (IO binding on), and CPU elsewhere. The numbers are the runner's cost for
nets of this size; the real nets are heavier (OSNet x1.0: ~0.98 GMAC per
256x128 crop by its paper, i.e. ~8x this re-ID net; FoundationStereo far more).

* stereo: ``left``/``right`` [1,3,480,640] -> ``disparity`` [1,1,480,640]; a
  shared 2-layer stride-4 feature net, 3 convs on the concatenated features,
  x4 bilinear upsampling (~3.0 GMAC per pair).
* re-ID: ``images`` [16,3,256,128] -> ``features`` [16,512]; 4 stride-2 convs,
  global pool, linear (~1.9 GMAC per batch of 16).

Each net gets two rows: ``preprocess`` (the adapter's pure numpy part: for
stereo normalize + pad the pair, for re-ID crop/resize/normalize 16 boxes of a
1280x720 frame) and ``run`` (``runner.run`` on ready tensors). Prints JSON, then
a markdown table (unless ``--json``).

Usage: ``python bench/onnx_runner.py [--quick] [--json] [--threads N]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from pgg.perception.models import StereoNetConfig, reid_crops, stereo_preprocess
from pgg.perception.runners import OnnxRunner, RunnerConfig

STEREO_HW = (480, 640)
REID_BATCH = 16


def timed(fn: Callable[[], object], repeats: int, min_s: float) -> float:
    """Best-of-``repeats`` seconds per call; each repeat loops until ``min_s`` has passed."""
    fn()  # warm-up: first-call allocations, lazy kernel selection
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


def export_nets(out_dir: Path) -> dict[str, Path]:
    """Export the bench stereo and re-ID nets into ``out_dir``; returns their paths."""
    try:
        import torch
        from torch import nn
        from torch.nn import functional as F  # noqa: N812
    except ImportError as exc:
        raise SystemExit("bench/onnx_runner.py exports its nets with torch: "
                         "pip install 'pgg[torch]'") from exc

    def block(cin: int, cout: int, stride: int) -> nn.Module:
        """3x3 conv + ReLU."""
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.ReLU())

    class Stereo(nn.Module):
        """Shared stride-4 features of both views, a conv head on their concatenation."""

        def __init__(self) -> None:
            super().__init__()
            self.features = nn.Sequential(block(3, 32, 2), block(32, 64, 2))
            self.head = nn.Sequential(block(128, 64, 1), block(64, 64, 1),
                                      nn.Conv2d(64, 1, 3, 1, 1))

        def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
            cost = torch.cat([self.features(left), self.features(right)], 1)
            return F.interpolate(F.softplus(self.head(cost)), scale_factor=4.0, mode="bilinear")

    class Reid(nn.Module):
        """Four stride-2 conv blocks, global average pool, linear to 512."""

        def __init__(self) -> None:
            super().__init__()
            self.body = nn.Sequential(block(3, 32, 2), block(32, 64, 2), block(64, 128, 2),
                                      block(128, 256, 2))
            self.fc = nn.Linear(256, 512)

        def forward(self, images: torch.Tensor) -> torch.Tensor:
            return self.fc(self.body(images).mean(dim=(2, 3)))

    torch.manual_seed(0)
    paths = {"stereo": out_dir / "stereo.onnx", "reid": out_dir / "osnet.onnx"}
    x = torch.zeros(1, 3, *STEREO_HW)
    with warnings.catch_warnings():  # the legacy exporter announces its deprecation
        warnings.simplefilter("ignore")
        torch.onnx.export(Stereo().eval(), (x, x), str(paths["stereo"]),
                          input_names=["left", "right"], output_names=["disparity"],
                          dynamic_axes={"left": {2: "H", 3: "W"}, "right": {2: "H", 3: "W"},
                                        "disparity": {2: "H", 3: "W"}}, dynamo=False)
        torch.onnx.export(Reid().eval(), (torch.zeros(REID_BATCH, 3, 256, 128),),
                          str(paths["reid"]), input_names=["images"], output_names=["features"],
                          dynamic_axes={"images": {0: "N"}, "features": {0: "N"}}, dynamo=False)
    return paths


def _row(what: str, stage: str, shape: str, sec: float, items: int, runner: OnnxRunner
         ) -> dict[str, Any]:
    """One table row for a timing of ``sec`` seconds per call over ``items`` items."""
    return {"net": what, "stage": stage, "input": shape, "providers": runner.providers,
            "io_binding": runner.uses_io_binding, "per_s": round(1.0 / sec, 2),
            "ms": round(1e3 * sec, 3), "items_per_s": round(items / sec, 1)}


def onnx_rows(repeats: int = 3, min_s: float = 1.0, threads: int = 0) -> list[dict[str, Any]]:
    """Throughput rows: per net a ``preprocess`` and a ``run`` row (ms and inferences/s).

    Args:
        repeats: best-of count.
        min_s: seconds each repeat loops for.
        threads: onnxruntime intra-op threads (0: its default, all cores).
    """
    rng = np.random.default_rng(0)
    config = RunnerConfig(intra_op_threads=threads)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        paths = export_nets(Path(tmp))
        stereo = OnnxRunner(paths["stereo"], config)
        reid = OnnxRunner(paths["reid"], config)
    left = rng.integers(0, 256, (*STEREO_HW, 3), dtype=np.uint8)
    right = np.roll(left, -8, axis=1)
    cfg = StereoNetConfig()
    lt, rt = stereo_preprocess(left, right, cfg)
    shape = f"2x[1,3,{STEREO_HW[0]},{STEREO_HW[1]}]"
    rows.append(_row("stereo", "preprocess", shape,
                     timed(lambda: stereo_preprocess(left, right, cfg), repeats, min_s), 1, stereo))
    rows.append(_row("stereo", "run", shape,
                     timed(lambda: stereo.run({"left": lt, "right": rt}), repeats, min_s), 1,
                     stereo))
    frame = rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8)
    x0 = rng.uniform(0, 1100, REID_BATCH)
    y0 = rng.uniform(0, 400, REID_BATCH)
    boxes = np.stack([x0, y0, x0 + rng.uniform(40, 180, REID_BATCH),
                      y0 + rng.uniform(100, 320, REID_BATCH)], axis=1)
    crops = reid_crops(frame, boxes)
    shape = f"[{REID_BATCH},3,256,128]"
    rows.append(_row("reid", "preprocess", shape,
                     timed(lambda: reid_crops(frame, boxes), repeats, min_s), REID_BATCH, reid))
    rows.append(_row("reid", "run", shape,
                     timed(lambda: reid.run({"images": crops}), repeats, min_s), REID_BATCH, reid))
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown table of :func:`onnx_rows`."""
    lines = ["| net | stage | input | providers | IO binding | inferences/s | ms/inference "
             "| items/s |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['net']} | {r['stage']} | {r['input']} | "
                     f"{', '.join(p.removesuffix('ExecutionProvider') for p in r['providers'])} | "
                     f"{'yes' if r['io_binding'] else 'no'} | {r['per_s']} | {r['ms']} | "
                     f"{r['items_per_s']} |")
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """Command-line options."""
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--min-seconds", type=float, default=1.0, help="per repeat")
    p.add_argument("--threads", type=int, default=0, help="onnxruntime intra-op threads")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--quick", action="store_true", help="one repeat of >= 0.2 s")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print JSON (and the table unless ``--json``)."""
    args = parse_args(argv)
    repeats, min_s = (1, 0.2) if args.quick else (args.repeats, args.min_seconds)
    res: dict[str, Any] = {"onnxruntime": ort.__version__,
                           "available_providers": ort.get_available_providers(),
                           "intra_op_threads": args.threads,
                           "rows": onnx_rows(repeats, min_s, args.threads)}
    print(json.dumps(res, indent=2))
    if not args.json:
        print()
        print(table(res["rows"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
