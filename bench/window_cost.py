"""CPU cost per window of :func:`pgg.grounding.window.ground_window`, split by stage.

Replays the bundled sample recording (state carried across windows) once per model
(``paper``, ``default``) and reports CPU milliseconds per window (``time.process_time``,
single-threaded BLAS), best of ``--repeat`` replays, in total and per stage:

* ``projection``: ``project_pixels`` + ``bearing_interval`` (pixels -> ENU);
* ``building`` / ``path``: association of building / path detections with the map
  (candidate query, visibility, belief update);
* ``own_path``: the "path under the robot" update from the poses;
* ``persons``: the person Kalman updates;
* ``facts``: building the facts of the touched tracks;
* ``other``: the rest (flattening, checks, counts, state copy).

The stages are timed by wrapping the functions ``ground_window`` calls through its
module namespace, so nothing in ``pgg`` changes to be measured. The wrappers add a
few microseconds per call; ``total`` is measured without them.

``batched`` (``--batch 1,4,16``): the sample replayed as B robots at once, each
step's B windows grounded together by :func:`pgg.grounding.window.ground_windows`
(one association update for all, as the grounding service does for concurrent
requests): CPU milliseconds per window of the default model, B = 1 being
:func:`ground_window` itself.

``untracked``: the sample with every ``track_id`` removed (a robot without a tracker
of its own), so pgg's ByteTrack names the detections first: CPU milliseconds per
window of :func:`pgg.grounding.window_tracking.track_window` (the labels of a frame
in one joint ``update_many``) against the baseline, in the same run, of one
``pgg.tracking.update`` per label and frame (how ``track_window`` tracked before),
which gives the same ids; and of the default model's whole ``ground_window``.

Usage: ``python bench/window_cost.py [--repeat N] [--windows N] [--batch 1,4,16] [--json]``.
"""

# ruff: noqa: E402  (thread limits must be set before numpy is imported)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from pgg.demo import SAMPLE
from pgg.grounding import window as win
from pgg.grounding.config import AssociationConfig
from pgg.grounding.window_tracking import track_window
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Window
from pgg.sim import read_recording
from pgg.tracking import ByteTrackConfig, TrackerState
from pgg.tracking import update as bytetrack_update

STAGES = ("projection", "building", "path", "own_path", "persons", "facts", "other")
MODELS = ("paper", "default")


def _stage_of(name: str, args: tuple[Any, ...]) -> str:
    if name in ("project_pixels", "bearing_interval"):
        return "projection"
    if name == "_associate":
        return str(args[1])  # kind
    return {"own_path_updates": "own_path", "update_persons": "persons",
            "facts_for": "facts"}[name]


@contextmanager
def _timed(spent: dict[str, float]) -> Iterator[None]:
    """Wrap the stage functions of :mod:`pgg.grounding.window`; add CPU seconds to ``spent``."""
    names = ("project_pixels", "bearing_interval", "_associate", "own_path_updates",
             "update_persons", "facts_for")
    saved = {n: getattr(win, n) for n in names}

    def wrap(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                stage = _stage_of(name, args)
                spent[stage] = spent.get(stage, 0.0) + time.process_time() - t0
        return timed

    for n, fn in saved.items():
        setattr(win, n, wrap(n, fn))
    try:
        yield
    finally:
        for n, fn in saved.items():
            setattr(win, n, fn)


def _replay(osm_map: OsmMap, windows: list[Window], cfg: win.GroundingConfig) -> float:
    state = win.RecordingState()
    t0 = time.process_time()
    for w in windows:
        _, state = win.ground_window(osm_map, w, state, cfg)
    return time.process_time() - t0


def measure(osm_map: OsmMap, windows: list[Window], model: str, repeat: int
            ) -> dict[str, float]:
    """Best-of-``repeat`` CPU ms per window: ``total`` and each of :data:`STAGES`."""
    cfg = win.GroundingConfig(association=getattr(AssociationConfig, model)())
    _replay(osm_map, windows[:2], cfg)  # warm caches and lazy imports
    n = len(windows)
    total = min(_replay(osm_map, windows, cfg) for _ in range(repeat))
    best = dict.fromkeys(STAGES, float("inf"))
    for _ in range(repeat):
        spent: dict[str, float] = {}
        with _timed(spent):
            wrapped = _replay(osm_map, windows, cfg)
        spent["other"] = wrapped - sum(spent.values())
        for stage in STAGES:
            best[stage] = min(best[stage], spent.get(stage, 0.0))
    out = {"total": 1e3 * total / n}
    out.update({s: 1e3 * best[s] / n for s in STAGES})
    return out


def measure_batched(osm_map: OsmMap, windows: list[Window], batch: int, repeat: int) -> float:
    """Best-of-``repeat`` CPU ms per window, ``batch`` recordings grounded together."""
    cfg = win.GroundingConfig()
    best = float("inf")
    for _ in range(repeat):
        states = [win.RecordingState() for _ in range(batch)]
        t0 = time.process_time()
        for w in windows:
            states_in = states
            if batch == 1:
                states[0] = win.ground_window(osm_map, w, states[0], cfg)[1]
                continue
            states = []
            for out in win.ground_windows(osm_map, [(w, st) for st in states_in], cfg):
                if isinstance(out, Exception):
                    raise out
                states.append(out[1])
        best = min(best, time.process_time() - t0)
    return 1e3 * best / (len(windows) * batch)


def without_ids(window: Window) -> Window:
    """``window`` with every detection's ``track_id`` removed."""
    frames = [f.model_copy(update={"detections": [d.model_copy(update={"track_id": None})
                                                  for d in f.detections]})
              for f in window.frames]
    return window.model_copy(update={"frames": frames})


def _track_per_label(windows: list[Window], config: ByteTrackConfig) -> list[list[str]]:
    """The baseline: each label's tracker over each window's frames, one update per
    label and frame; returns each frame's ids, in detection order, of the detections
    given one (to check against ``track_window``, which drops the others)."""
    trackers: dict[str, TrackerState] = {}
    given: list[list[str]] = []
    for w in windows:
        ids: dict[tuple[int, int], int] = {}
        for label in sorted({d.label for f in w.frames for d in f.detections}):
            state = trackers.get(label, TrackerState.empty())
            for k, frame in enumerate(w.frames):
                rows = [i for i, d in enumerate(frame.detections) if d.label == label]
                if rows:
                    state, got = bytetrack_update(
                        state, [frame.detections[i].bbox_xyxy_px for i in rows],
                        [frame.detections[i].score for i in rows], frame.t_s, config)
                    ids.update(zip(((k, i) for i in rows), got.tolist(), strict=True))
            trackers[label] = state
        given.extend([f"pgg-{ids[(k, i)]}" for i in range(len(f.detections)) if ids[(k, i)] >= 0]
                     for k, f in enumerate(w.frames))
    return given


def _track_joint(windows: list[Window], config: ByteTrackConfig) -> list[list[str]]:
    """``track_window`` over the windows; each frame's ids, in detection order."""
    trackers: dict[str, TrackerState] = {}
    given: list[list[str]] = []
    for w in windows:
        tracked, trackers, _ = track_window(w, trackers, config)
        given.extend([str(d.track_id) for d in f.detections] for f in tracked.frames)
    return given


def measure_untracked(osm_map: OsmMap, windows: list[Window], repeat: int
                      ) -> dict[str, float]:
    """Best-of-``repeat`` CPU ms per id-less window: tracking per label (baseline),
    tracking jointly (``track_window``) and the default model's ``ground_window``."""
    bare = [without_ids(w) for w in windows]
    cfg = win.GroundingConfig()
    assert cfg.tracking is not None
    if _track_per_label(bare, cfg.tracking) != _track_joint(bare, cfg.tracking):
        raise SystemExit("joint and per-label tracking gave different ids")
    runs = {"track_per_label": _track_per_label, "track_window": _track_joint}
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeat):  # interleaved: this machine's speed drifts within minutes
        for name, run in runs.items():
            t0 = time.process_time()
            run(bare, cfg.tracking)
            best[name] = min(best[name], time.process_time() - t0)
    out = {name: 1e3 * b / len(bare) for name, b in best.items()}
    out["ground_window"] = 1e3 * min(_replay(osm_map, bare, cfg) for _ in range(repeat)) / len(bare)
    return out


def main() -> None:
    """Parse arguments, measure both models, print JSON and a table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="replays per model (best of)")
    parser.add_argument("--windows", type=int, default=0, help="only the first N (0: all)")
    parser.add_argument("--batch", default="1,4,16",
                        help="comma-separated batch sizes for the batched replay ('' skips)")
    parser.add_argument("--json", action="store_true", help="print the JSON only")
    args = parser.parse_args()
    recording = read_recording(SAMPLE)
    windows = recording.windows[:args.windows] if args.windows else recording.windows
    osm_map = load_map(BUNDLED_MAP)
    n_det = sum(len(f.detections) for w in windows for f in w.frames) / max(len(windows), 1)
    result: dict[str, Any] = {
        "windows": len(windows), "detections_per_window": round(n_det, 1),
        "repeat": args.repeat, "unit": "cpu_ms_per_window",
        "models": {m: {k: round(v, 3) for k, v in measure(osm_map, windows, m,
                                                          args.repeat).items()}
                   for m in MODELS},
    }
    batches = [int(b) for b in args.batch.split(",") if b.strip()]
    result["batched"] = {str(b): round(measure_batched(osm_map, windows, b, args.repeat), 3)
                         for b in batches}
    result["untracked"] = {k: round(v, 3) for k, v in
                           measure_untracked(osm_map, windows, args.repeat).items()}
    print(json.dumps(result))
    if args.json:
        return
    cols = ("total", *STAGES)
    print()
    print("| model | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for m in MODELS:
        row = result["models"][m]
        print(f"| {m} | " + " | ".join(f"{row[c]:.2f}" for c in cols) + " |")
    if batches:
        print()
        print("| default, windows grounded together | " + " | ".join(map(str, batches)) + " |")
        print("|---" * (len(batches) + 1) + "|")
        print("| CPU ms per window | " + " | ".join(f"{result['batched'][str(b)]:.2f}"
                                               for b in batches) + " |")
    u = result["untracked"]
    print()
    print("| without track ids (CPU ms per window) | tracking, one update per label "
          "and frame (baseline) | tracking, labels of a frame together (track_window) | "
          "ground_window (default) |")
    print("|---|---|---|---|")
    print(f"| sample | {u['track_per_label']:.2f} | {u['track_window']:.2f} | "
          f"{u['ground_window']:.2f} |")


if __name__ == "__main__":
    main()
