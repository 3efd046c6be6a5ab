"""The detector and stereo model: true sightings -> noisy detections with track ids.

Misses grow with range and with the hidden fraction; boxes jitter; depth gets
stereo noise ``sigma_z = z^2 sigma_disp / (f B)`` and, now and then, bleeds onto
a nearer occluder (depth times U(0.3, 0.8)); real objects keep a track id
across frames and windows until a switch; false positives are short tracks
with fresh ids and random depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.special import ndtr

from pgg.sim.config import ScenarioConfig
from pgg.sim.sightings import BUILDING, CAR, PATH, PERSON, Sightings

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

MIN_DEPTH_M = 0.3
"""Smallest depth the stereo matcher reports, metres."""


@dataclass
class FalsePositive:
    """A spurious track: label kind, box (4,) px, depth m, frames left, id."""

    kind: int
    box: FloatArray
    depth_m: float
    frames_left: int
    track_id: str


@dataclass
class TrackState:
    """Detector state carried from frame to frame across windows."""

    ids: dict[tuple[int, int], str] = field(default_factory=dict)
    appearance: dict[tuple[int, int], float] = field(default_factory=dict)
    """Each real object's standard-normal "how hard to detect" draw, fixed for life."""
    next_id: int = 1
    fps: list[FalsePositive] = field(default_factory=list)

    def fresh(self) -> str:
        """A new track id."""
        tid = f"t{self.next_id:05d}"
        self.next_id += 1
        return tid


@dataclass(frozen=True)
class NoisyDetections:
    """M detections of one window, sorted by frame (parallel arrays).

    Attributes:
        frame, kind, obj: as in :class:`Sightings`; ``obj`` is -1 for false positives.
        bbox: (M, 4) pixels; depth_m: (M,) metres; score: (M,) 0-1.
        track_id: M track ids.
    """

    frame: npt.NDArray[np.int64]
    kind: npt.NDArray[np.int64]
    obj: npt.NDArray[np.int64]
    bbox: FloatArray
    depth_m: FloatArray
    score: FloatArray
    track_id: list[str]


def _jitter(cfg: ScenarioConfig, rng: np.random.Generator, box: FloatArray) -> FloatArray:
    out = box + rng.normal(0.0, 1.0, box.shape) * cfg.bbox_jitter_px
    x0, x1 = np.minimum(out[:, 0], out[:, 2]), np.maximum(out[:, 0], out[:, 2])
    y0, y1 = np.minimum(out[:, 1], out[:, 3]), np.maximum(out[:, 1], out[:, 3])
    x0, y0 = np.clip(x0, 0.0, cfg.width_px - 1.0), np.clip(y0, 0.0, cfg.height_px - 1.0)
    x1 = np.clip(np.maximum(x1, x0 + 1.0), 1.0, float(cfg.width_px))
    y1 = np.clip(np.maximum(y1, y0 + 1.0), 1.0, float(cfg.height_px))
    return np.column_stack([x0, y0, x1, y1])


def _kept(cfg: ScenarioConfig, rng: np.random.Generator, seen: Sightings,
          p_miss: FloatArray, state: TrackState) -> BoolArray:
    """Which sightings the detector finds: each with probability ``1 - p_miss``, the
    misses of one object correlated across frames (``miss_correlation``).

    A detector fails on an object for reasons that persist from frame to frame at
    20 Hz: its texture, contrast, lighting and size change little while the robot
    moves a few centimetres. A Gaussian copula keeps each sighting's miss
    probability and correlates the misses: the object's fixed appearance draw
    ``a`` and a per-frame draw ``e`` (both standard normal) give
    ``Phi(sqrt(rho) a + sqrt(1 - rho) e) >= p_miss``. With ``rho = 0`` misses are
    independent per frame and an object seen in 60 frames is almost never missed
    for a whole window; with ``rho`` near 1 a hard, far or half-hidden facade is
    missed for as long as it stays hard, as real detectors do.
    """
    rho = cfg.miss_correlation
    if rho <= 0.0:
        kept: BoolArray = rng.random(len(seen)) >= p_miss
        return kept
    keys = list(zip(seen.kind.tolist(), seen.obj.tolist(), strict=True))
    for key in dict.fromkeys(keys):
        if key not in state.appearance:
            state.appearance[key] = float(rng.normal())
    a = np.fromiter((state.appearance[k] for k in keys), dtype=np.float64, count=len(keys))
    e = rng.normal(0.0, 1.0, len(seen))
    kept = ndtr(np.sqrt(rho) * a + np.sqrt(1.0 - rho) * e) >= p_miss
    return kept


def stereo_depth(cfg: ScenarioConfig, rng: np.random.Generator, z: FloatArray,
                 sigma_disp_px: FloatArray | float | None = None) -> FloatArray:
    """Noisy stereo depth (M,) metres for true optical z (M,): z^2 law plus mask bleed.

    ``sigma_disp_px`` (scalar or (M,)) overrides ``cfg.sigma_disp_px``.
    """
    disp = cfg.sigma_disp_px if sigma_disp_px is None else sigma_disp_px
    sigma = z * z * disp / (cfg.focal_px * cfg.baseline_m)
    noisy = z + rng.normal(0.0, 1.0, len(z)) * sigma
    bled = rng.random(len(z)) < cfg.bleed_prob
    factor = rng.uniform(*cfg.bleed_factor, len(z))
    noisy = np.where(bled, noisy * factor, noisy)
    result: FloatArray = np.clip(noisy, MIN_DEPTH_M, 1.0e4)
    return result


def _fp_box(cfg: ScenarioConfig, rng: np.random.Generator, kind: int) -> FloatArray:
    w_img, h_img = float(cfg.width_px), float(cfg.height_px)
    if kind == BUILDING:
        w, h = rng.uniform(150, 800), rng.uniform(300, 1000)
        cy = rng.uniform(0.25, 0.5) * h_img
    elif kind == PATH:
        w, h = rng.uniform(200, 1000), rng.uniform(60, 250)
        cy = rng.uniform(0.6, 0.9) * h_img
    elif kind == PERSON:
        w = rng.uniform(15, 90)
        h, cy = 3.5 * w, rng.uniform(0.45, 0.6) * h_img
    else:
        w = rng.uniform(60, 350)
        h, cy = 0.45 * w, rng.uniform(0.5, 0.65) * h_img
    cx = rng.uniform(0.05, 0.95) * w_img
    box = np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
    box[[0, 2]] = np.clip(box[[0, 2]], 0.0, w_img)
    box[[1, 3]] = np.clip(box[[1, 3]], 0.0, h_img)
    return box


def detect(cfg: ScenarioConfig, rng: np.random.Generator, fp_rng: np.random.Generator,
           seen: Sightings, n_frames: int, state: TrackState) -> NoisyDetections:
    """Apply misses, noise, false positives and track ids to one window's sightings.

    ``state`` is updated in place (track ids and live false positives carry over).
    """
    p_miss = np.clip(cfg.miss_base + cfg.miss_range * seen.range_frac ** 2
                     + cfg.miss_occlusion * seen.hidden_frac, 0.0, 0.95)
    kept = _kept(cfg, rng, seen, p_miss, state)
    box = _jitter(cfg, rng, seen.bbox)
    # Ground regions are low-texture: stereo matching on asphalt is noisier.
    disp = np.where(seen.kind == PATH, cfg.path_sigma_disp_px, cfg.sigma_disp_px)
    depth = stereo_depth(cfg, rng, seen.depth_m, disp)
    score = np.clip(0.95 - 0.3 * seen.range_frac - 0.2 * seen.hidden_frac
                    + rng.normal(0.0, 1.0, len(seen)) * cfg.score_sigma, 0.05, 1.0)
    switch = rng.random(len(seen)) < cfg.id_switch_prob
    frames, kinds, objs, boxes, depths, scores, ids = [], [], [], [], [], [], []
    bounds = np.searchsorted(seen.frame, np.arange(n_frames + 1))
    weights = np.asarray(cfg.fp_label_weights, dtype=np.float64)
    weights = weights / weights.sum()
    for f in range(n_frames):
        for i in range(bounds[f], bounds[f + 1]):
            key = (int(seen.kind[i]), int(seen.obj[i]))
            if key not in state.ids or switch[i]:
                state.ids[key] = state.fresh()
            if not kept[i]:
                continue
            frames.append(f)
            kinds.append(key[0])
            objs.append(key[1])
            boxes.append(box[i])
            depths.append(depth[i])
            scores.append(score[i])
            ids.append(state.ids[key])
        for _ in range(int(fp_rng.poisson(cfg.fp_per_frame))):
            kind = int(fp_rng.choice(4, p=weights))
            state.fps.append(FalsePositive(
                kind=kind, box=_fp_box(cfg, fp_rng, kind),
                depth_m=float(fp_rng.uniform(*cfg.fp_depth_m)),
                frames_left=int(fp_rng.integers(cfg.fp_life_frames[0],
                                                cfg.fp_life_frames[1] + 1)),
                track_id=state.fresh()))
        for fp in state.fps:
            frames.append(f)
            kinds.append(fp.kind)
            objs.append(-1)
            boxes.append(_jitter(cfg, fp_rng, fp.box[None, :])[0])
            depths.append(float(stereo_depth(cfg, fp_rng, np.array([fp.depth_m]))[0]))
            scores.append(float(fp_rng.uniform(0.3, 0.7)))
            ids.append(fp.track_id)
            fp.frames_left -= 1
        state.fps = [fp for fp in state.fps if fp.frames_left > 0]
    return NoisyDetections(
        frame=np.asarray(frames, dtype=np.int64), kind=np.asarray(kinds, dtype=np.int64),
        obj=np.asarray(objs, dtype=np.int64),
        bbox=np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
        depth_m=np.asarray(depths, dtype=np.float64), score=np.asarray(scores), track_id=ids)


__all__ = ["BUILDING", "CAR", "PATH", "PERSON", "NoisyDetections", "TrackState", "detect",
           "stereo_depth"]
