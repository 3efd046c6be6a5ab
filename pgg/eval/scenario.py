"""Score grounding on a simulated recording against its ground truth (the paper's Table I).

A recording is the windows a robot sent plus one truth record per window
(:mod:`pgg.sim`). Every window is grounded in order with one configuration;
per window the predicted OSM ids are compared with three references, as in
the paper:

- ``osm_vs_gt`` (end to end): matched ids of the window's tracks vs the ids
  truly visible;
- ``osm_vs_detection`` (association alone): matched ids of the detected
  tracks vs the true ids of the objects the detector found (false positives
  count against the prediction unless the filter says "not in the map");
- ``gt_vs_detection`` (the detector): the true ids of the detected objects
  (a false positive is its own wrong id) vs the ids truly visible.

As in the paper ("the best match of a track is the argmax of its final
belief"), a track's prediction in every window it appears in is its match at
the end of the recording; ``online`` sets keep the match as it stood after each
window, for a service that must answer before the recording ends.

Speeds: the RTS-smoothed speed of every person track observed for at least
``min_track_s`` against the true speed at the same times. Cars: per window
unique car tracks vs real cars in view.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.eval.metrics import Estimate, count_mae, f1_with_ci, rmse, subset_accuracy_with_ci
from pgg.grounding.association import summarize
from pgg.grounding.fold import history_sums
from pgg.grounding.persons import latest_person_tracks
from pgg.grounding.window import ROBOT_PATH_TRACK, GroundingConfig, RecordingState, ground_window
from pgg.osm.features import key_to_id
from pgg.osm.map import OsmMap
from pgg.schemas import Fact, Window

FloatArray = npt.NDArray[np.float64]

KINDS = ("building", "path")
#: Online speeds are scored for person tracks at least this old (s), as the
#: finalized ones are for tracks tracked at least this long.
ONLINE_MIN_AGE_S = 3.0
COMPARISONS = ("osm_vs_gt", "osm_vs_detection", "gt_vs_detection")
#: comparison -> (predicted, reference) :class:`WindowSets` fields
_CELL_SETS = {"osm_vs_gt": ("predicted", "visible"),
              "osm_vs_detection": ("predicted_detected", "detected_true"),
              "gt_vs_detection": ("detected", "visible")}


@dataclass
class WindowSets:
    """Per-window id sets of one category for the three comparisons."""

    predicted: list[set[str]] = field(default_factory=list)  # all tracks of the window
    predicted_detected: list[set[str]] = field(default_factory=list)  # detection tracks only
    online: list[set[str]] = field(default_factory=list)  # matches as they stood then
    detected: list[set[str]] = field(default_factory=list)  # true ids of detections (+ FPs)
    detected_true: list[set[str]] = field(default_factory=list)  # true ids, FPs left out
    visible: list[set[str]] = field(default_factory=list)  # ground truth


@dataclass
class RecordingScore:
    """Everything needed to pool a recording's results with others'."""

    sets: dict[str, WindowSets]
    speed_errors_kmh: list[float]
    speed_sample_errors_kmh: list[float]
    car_counts: list[tuple[int, int]]  # (predicted, true) per window
    #: (track age s, error km/h) of each window's person facts: the speed the window
    #: reported (the online filter's) against the true speed at its last observation
    online_speed_errors: list[tuple[float, float]] = field(default_factory=list)


def _check_truth(windows: Sequence[Window], truth: Sequence[Mapping[str, Any]]) -> None:
    if len(windows) != len(truth):
        raise InvalidInput("truth", f"has {len(truth)} records for {len(windows)} windows")
    for i, (w, t) in enumerate(zip(windows, truth, strict=True)):
        if t.get("window_id") != w.window_id:
            raise InvalidInput(f"truth[{i}].window_id",
                               f"is {t.get('window_id')!r}, window is {w.window_id!r}")


def score_recording(osm_map: OsmMap, windows: Sequence[Window],
                    truth: Sequence[Mapping[str, Any]], config: GroundingConfig,
                    *, min_track_s: float = 3.0) -> RecordingScore:
    """Ground every window in order and collect the per-window sets and errors.

    Raises:
        InvalidInput: truth records that do not line up with the windows.
    """
    _check_truth(windows, truth)
    sets = {kind: WindowSets() for kind in KINDS}
    state = RecordingState()
    cars: list[tuple[int, int]] = []
    person_truth: dict[str, tuple[list[float], list[float]]] = {}
    tracks_in: dict[str, list[list[str]]] = {kind: [] for kind in KINDS}
    robot_path: list[set[str]] = []
    online: list[tuple[float, float]] = []
    for window, t in zip(windows, truth, strict=True):
        result, state = ground_window(osm_map, window, state, config)
        dets: Mapping[str, Mapping[str, Any]] = t["detections"]
        robot_path.append({f.osm_id for f in result.facts if f.kind == "path"
                           and f.track_id == ROBOT_PATH_TRACK and f.osm_id})
        for kind in KINDS:
            s = sets[kind]
            facts = [f for f in result.facts if f.kind == kind]
            s.online.append({f.osm_id for f in facts if f.osm_id})
            tracks_in[kind].append([f"{kind}:{f.track_id}" for f in facts
                                    if f.track_id != ROBOT_PATH_TRACK])
            ids = {tid: d.get("osm_id") for tid, d in dets.items() if d["label"] == kind}
            s.detected_true.append({v for v in ids.values() if v})
            s.detected.append({v if v else f"false-positive:{tid}" for tid, v in ids.items()})
            s.visible.append(set(t[f"{kind}s_visible"]))
        cars.append((int(result.counts.get("car", 0)), int(t["car_count"])))
        for tid, p in t.get("persons", {}).items():
            times, speeds = person_truth.setdefault(tid, ([], []))
            times.extend(p["t_s"])
            speeds.extend(p["speed_kmh"])
        online.extend(_online_speed_errors(result.facts, state, person_truth))
    final = {name: summarize(belief).best_key for name, belief in state.beliefs.items()}
    for kind in KINDS:
        for w, names in enumerate(tracks_in[kind]):
            matched = {key_to_id(k) for k in (final.get(n) for n in names) if k is not None}
            sets[kind].predicted_detected.append(matched)
            sets[kind].predicted.append(matched | (robot_path[w] if kind == "path" else set()))
    errors, sample_errors = _speed_errors(state, person_truth, config, min_track_s)
    return RecordingScore(sets, errors, sample_errors, cars, online)


def _online_speed_errors(facts: Sequence[Fact], state: RecordingState,
                         person_truth: Mapping[str, tuple[list[float], list[float]]],
                         ) -> list[tuple[float, float]]:
    """``(age s, error km/h)`` of a window's person facts against the truth.

    A person fact speaks for the latest track of its pseudonym (as
    :func:`pgg.grounding.facts.facts_for` picks it); its truth is that simulated
    person's true speed at the track's last observation, its age the time since
    the track's first observation.
    """
    latest = latest_person_tracks(state.persons, state.persons)
    out: list[tuple[float, float]] = []
    for fact in facts:
        if fact.kind != "person" or fact.speed_kmh is None or fact.track_id not in latest:
            continue
        name = latest[fact.track_id]
        truth = person_truth.get(name.split(":", 1)[1])
        if not truth or not truth[0]:
            continue
        track = state.persons[name]
        t_last = track.state.t_s
        true_speed = float(_true_speed_at(truth, np.array([t_last]))[0])
        out.append((t_last - track.first_observation()[0], fact.speed_kmh - true_speed))
    return out


def _true_speed_at(truth: tuple[list[float], list[float]], t_s: FloatArray) -> FloatArray:
    """A simulated person's true speed (km/h) at times ``t_s``, interpolated from its
    truth samples ``(times, speeds)`` (in any order)."""
    t_true, v_true = (np.asarray(a, dtype=np.float64) for a in truth)
    order = np.argsort(t_true)
    out: FloatArray = np.interp(t_s, t_true[order], v_true[order])
    return out


def _speed_errors(state: RecordingState, person_truth: Mapping[str, tuple[list[float],
                  list[float]]], config: GroundingConfig, min_track_s: float,
                  ) -> tuple[list[float], list[float]]:
    """Mean-speed error per person track (and per sample) for tracks >= ``min_track_s``.

    A track's speed is what :func:`pgg.grounding.facts.finalize` makes of it alone:
    its folded sums (:mod:`pgg.grounding.fold`) plus the smoothing of its kept
    history (from the folds' prior) after ``counted_until_t_s``. The folded
    samples' times are not kept, so their truth is the true speed's mean over the
    truth samples of the folded span (the track's first observation to
    ``counted_until_t_s``; inliers are spread over it like the detections), and
    the per-sample errors cover the kept samples only (all of them for a track
    that never folded).
    """
    errors: list[float] = []
    samples: list[float] = []
    for name, track in state.persons.items():
        tid = name.split(":", 1)[1]
        f = track.folded
        prior = None if f is None else f.prior
        if (tid not in person_truth or track.n_observations < 3
                or len(track.t_s) < (1 if prior is not None else 2)):
            continue
        t_first = track.first_observation()[0]
        if track.t_s[-1] - t_first < min_track_s:
            continue
        # scored whether or not the service would withhold the speed (coherent)
        smooth_t, speed, _, _ = history_sums(track.t_s, track.z_enu, track.r_enu,
                                             [track.counted_until_t_s] * len(track.t_s),
                                             config.kalman, None if f is None else f.scale,
                                             prior)
        truth_at = _true_speed_at(person_truth[tid], smooth_t)
        t_true, v_true = (np.asarray(a, dtype=np.float64) for a in person_truth[tid])
        speed_sum, truth_sum, n = float(speed.sum()), float(truth_at.sum()), len(speed)
        if f is not None and f.n_samples:
            span = (t_true >= f.first_t_s) & (t_true <= f.counted_until_t_s)
            truth_folded = (float(v_true[span].mean()) if span.any() else
                            float(_true_speed_at(person_truth[tid],
                                                 np.array([f.counted_until_t_s]))[0]))
            speed_sum += f.speed_sum_kmh
            truth_sum += truth_folded * f.n_samples
            n += f.n_samples
        if not n:
            continue
        errors.append(speed_sum / n - truth_sum / n)
        samples.extend((speed - truth_at).tolist())
    return errors, samples


def _pool(scores: Sequence[RecordingScore], kind: str, attr: str) -> list[set[str]]:
    out: list[set[str]] = []
    for s in scores:
        out.extend(getattr(s.sets[kind], attr))
    return out


def cell_basis(preds: Sequence[set[str]], refs: Sequence[set[str]]) -> dict[str, int]:
    """What one Table I cell rests on: ``n_windows``, ``n_reference_windows`` (windows
    whose reference set holds an object), ``n_reference_objects`` and
    ``n_predicted_objects`` (distinct ids over all windows).

    A cell without reference objects measures nothing of its kind: its F1 is 1 (two
    empty sets, :mod:`pgg.eval.metrics`) or 0 (false positives alone), its subset
    accuracy the share of windows without a false positive; a report says "n/a".
    """
    return {"n_windows": len(refs), "n_reference_windows": sum(1 for r in refs if r),
            "n_reference_objects": len(set().union(*refs)),
            "n_predicted_objects": len(set().union(*preds))}


def has_reference(basis: Mapping[str, int]) -> bool:
    """Whether a cell of :func:`cell_basis` has any reference object to be scored on."""
    return basis["n_reference_objects"] > 0


def _estimates(preds: list[set[str]], refs: list[set[str]], seed: int,
               n_resamples: int) -> dict[str, Estimate]:
    return {"f1": f1_with_ci(preds, refs, n_resamples=n_resamples, seed=seed),
            "subset_accuracy": subset_accuracy_with_ci(preds, refs, n_resamples=n_resamples,
                                                       seed=seed)}


def summarize_scores(scores: Sequence[RecordingScore], *, seed: int = 0,
                     n_resamples: int = 2000) -> dict[str, Any]:
    """Pool recordings into Table I cells (F1 and subset accuracy with 95 % CIs),
    the speed RMSE (km/h, per track and per sample) and the car count MAE.

    ``table["basis"][category][comparison]`` is each cell's :func:`cell_basis`.
    """
    if not scores:
        raise InvalidInput("scores", "need at least one recording")
    table: dict[str, Any] = {}
    basis: dict[str, dict[str, dict[str, int]]] = {}
    for kind in KINDS:
        cells = {cmp: (_pool(scores, kind, pred), _pool(scores, kind, ref))
                 for cmp, (pred, ref) in _CELL_SETS.items()}
        table[f"{kind}s"] = {cmp: _estimates(p, r, seed, n_resamples)
                             for cmp, (p, r) in cells.items()}
        basis[f"{kind}s"] = {cmp: cell_basis(p, r) for cmp, (p, r) in cells.items()}
        table[f"{kind}s_online_f1"] = f1_with_ci(
            _pool(scores, kind, "online"), _pool(scores, kind, "visible"),
            n_resamples=n_resamples, seed=seed).value
    errors = [e for s in scores for e in s.speed_errors_kmh]
    samples = [e for s in scores for e in s.speed_sample_errors_kmh]
    cars = [c for s in scores for c in s.car_counts]
    zeros = [0.0] * len(errors)
    table["speed_rmse_kmh"] = rmse(errors, zeros) if errors else float("nan")
    table["speed_sample_rmse_kmh"] = (rmse(samples, [0.0] * len(samples)) if samples
                                      else float("nan"))
    table["n_person_tracks"] = len(errors)
    # what each window said: the online filter's speed, for tracks >= 3 s old then
    online = [e for s in scores for age, e in s.online_speed_errors if age >= ONLINE_MIN_AGE_S]
    table["speed_online_rmse_kmh"] = (rmse(online, [0.0] * len(online)) if online
                                      else float("nan"))
    table["n_online_speeds"] = len(online)
    table["car_count_mae"] = count_mae([p for p, _ in cars], [t for _, t in cars])
    table["n_windows"] = len(cars)
    table["basis"] = basis
    return table
