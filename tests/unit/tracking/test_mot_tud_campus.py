"""pgg's ByteTrack on real data: MOT15 TUD-Campus detections scored by py-motmetrics.

Pins pgg's own figures (so they cannot silently regress) and checks they reach
the peer ByteTracks' figures quoted in the data README (MOTA >= 0.58, IDF1 >= 0.60).
py-motmetrics is the oracle; the pinned numbers are what it gave for this
implementation with the default config (track_thresh 0.6, rescue_lost on).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pgg.tracking import ByteTrackConfig, TrackerState, read_mot, update

MOT = Path(__file__).resolve().parents[2] / "data" / "mot"
#: motmetrics on this implementation (default config, 25 fps), IoU 0.5: 359 ground
#: truth boxes, so one box more or less moves MOTA by 0.0028
PINNED = {"mota": 0.6267, "idf1": 0.7154}
PINNED_SWITCHES = 3
TOLERANCE = 0.001
PEERS = {"mota": 0.58, "idf1": 0.60}


def _motmetrics() -> Any:
    if not hasattr(np, "asfarray"):  # motmetrics 1.4 calls np.asfarray, gone in NumPy 2
        np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)  # type: ignore[attr-defined]
    import motmetrics

    return motmetrics


def _tlwh(b: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.c_[b[:, :2], b[:, 2:] - b[:, :2]]
    return out


def test_tud_campus_mota_idf1() -> None:
    mm = _motmetrics()
    det, gt = read_mot(MOT / "TUD-Campus-det.txt"), read_mot(MOT / "TUD-Campus-gt.txt")
    assert det.n_frames == gt.n_frames == 71
    cfg = ByteTrackConfig(frame_rate=25.0)
    acc = mm.MOTAccumulator(auto_id=True)
    state = TrackerState.empty()
    for k, (ds, gs) in enumerate(zip(det.frame_slices(), gt.frame_slices(), strict=True),
                                 start=1):
        state, ids = update(state, det.boxes[ds], det.scores[ds], k / 25.0, cfg)
        ok = ids >= 0
        dist = mm.distances.iou_matrix(_tlwh(gt.boxes[gs]), _tlwh(det.boxes[ds][ok]),
                                       max_iou=0.5)
        acc.update(gt.ids[gs], ids[ok], dist)
    summary = mm.metrics.create().compute(acc, metrics=["mota", "idf1", "num_switches"])
    got = {name: float(summary[name].iloc[0]) for name in ("mota", "idf1")}
    for name in ("mota", "idf1"):
        # both ways: a change of figures, better or worse, is made on purpose
        assert abs(got[name] - PINNED[name]) <= TOLERANCE, (name, got)
        assert got[name] >= PEERS[name], (name, got)
    assert int(summary["num_switches"].iloc[0]) == PINNED_SWITCHES  # peers: 5-7
