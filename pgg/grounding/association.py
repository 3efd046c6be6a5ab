"""Temporal Bayesian association of tracks with OSM elements (vectorized over tracks).

For each track and candidate element i, ``Belief_t(i) ∝ Belief_{t-1}(i) L_t(i)``
(DESIGN.md §2), in log space. One call folds a batch of N observations of T
tracks with M candidate rows into the tracks' states:

- a candidate absent from an update contributes the out-of-range likelihood
  ``L(radius)`` for that update (:mod:`pgg.grounding.likelihood`); so a candidate
  that first comes into range later enters at the track's ``floor`` (its prior plus
  ``log L(radius)`` per missed update) — consistent with candidates tracked all along;
- duplicate rows for one (observation, key) count once, with their best likelihood;
- the state keeps the ``top_k`` best candidates; a pruned candidate that comes
  back re-enters at the floor (a lower bound of its true score);
- the posterior is normalized over the kept candidates and the null hypothesis;
- under ``window_tempering`` a track's observations in one call (one window)
  are worth at most ``window_obs_eff`` independent ones: their log-likelihoods
  are scaled by ``min(1, window_obs_eff / n)`` (a tempered, or power, likelihood
  for correlated frames).

Cost: one sort of the S + M (state + row) entries by (track, key), a few
``reduceat``/``bincount`` passes and one sort of the merged groups for top-K.
No Python loop per observation, row or track.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.grounding.belief import LOG_MIN, BeliefBatch, TrackBelief
from pgg.grounding.config import AssociationConfig
from pgg.grounding.likelihood import log_likelihoods
from pgg.grounding.observations import CandidateRows, Observations

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

_KEY_BITS = 36  # OSM keys (id * 4 + type) fit in 36 bits today; others take the slow path


def _pair_codes(major: IntArray, key: IntArray) -> IntArray:
    """int64 codes that sort like the pairs ``(major, key)`` (major >= 0)."""
    if len(key) == 0:
        return np.empty(0, np.int64)
    if (int(key.min()) >= 0 and int(key.max()) < (1 << _KEY_BITS)
            and int(major.max()) < (1 << (62 - _KEY_BITS))):
        return (major << _KEY_BITS) | key
    uniq, rank = np.unique(key, return_inverse=True)
    return major * len(uniq) + rank.reshape(-1)


def _dedupe(rows_obs: IntArray, rows_key: IntArray, delta: FloatArray
            ) -> tuple[IntArray, IntArray, FloatArray]:
    """One row per (observation, key) pair, with the best gain of its duplicates."""
    codes = _pair_codes(rows_obs, rows_key)
    ordered = np.sort(codes)
    if not (ordered[1:] == ordered[:-1]).any():
        return rows_obs, rows_key, delta
    order = np.argsort(codes)
    start = np.flatnonzero(_first_of_run(codes[order]))
    return (rows_obs[order][start], rows_key[order][start],
            np.maximum.reduceat(delta[order], start))


def _first_of_run(sorted_values: IntArray) -> npt.NDArray[np.bool_]:
    """True where a run of equal values starts."""
    out = np.ones(len(sorted_values), dtype=np.bool_)
    out[1:] = sorted_values[1:] != sorted_values[:-1]
    return out


def update_batch(batch: BeliefBatch, obs: Observations, rows: CandidateRows,
                 config: AssociationConfig, weight: FloatArray | None = None) -> BeliefBatch:
    """Fold N observations and their M candidate rows into T track beliefs.

    Args:
        batch: the T tracks' current states (see :meth:`BeliefBatch.pack`).
        obs: N observations; ``obs.track_index`` indexes ``batch``.
        rows: M candidate rows; ``rows.obs_index`` indexes ``obs``. Zero rows is
            fine: every tracked candidate then gets the out-of-range likelihood.
        config: association parameters (must match how ``batch`` was created).
        weight: (N,) how many observations each one stands for (>= 1; the
            subsample of :func:`pgg.grounding.strides.stride_sample`): its
            log-likelihoods count that many times and a track's count for
            ``window_tempering`` and ``n_updates`` is the sum of its weights.
            None: 1 each.

    Returns:
        The new states. Tracks without observations are returned unchanged.

    Raises:
        InvalidInput: an index out of range, or a batch/config null mismatch.
    """
    t, n, m = batch.n_tracks, len(obs), len(rows)
    if batch.has_null != config.null_hypothesis:
        raise InvalidInput("beliefs", "null hypothesis presence does not match the config")
    if n and int(obs.track_index.max()) >= t:
        raise InvalidInput("observations.track_index", f"must be < {t} (tracks in batch)")
    if m and int(rows.obs_index.max()) >= n:
        raise InvalidInput("candidates.obs_index", f"must be < {n} (observations)")
    if weight is not None and (weight.shape != (n,) or not (weight >= 1.0).all()
                               or not np.isfinite(weight).all()):
        raise InvalidInput("weight", f"must be ({n},) finite values >= 1")
    ll, ll_floor, ll_null = log_likelihoods(obs, rows, config)
    tix = obs.track_index
    seen = np.bincount(tix, minlength=t)
    count = seen if weight is None else np.rint(
        np.bincount(tix, weights=weight, minlength=t)).astype(np.int64)
    w: FloatArray | None = weight
    if config.window_tempering and n:
        # A track's frames in one update share their errors: worth window_obs_eff at most.
        temper = np.minimum(1.0, config.window_obs_eff / np.maximum(count, 1))[tix]
        w = temper if weight is None else temper * weight
    if w is not None:
        ll, ll_floor, ll_null = ll * w[rows.obs_index], ll_floor * w, ll_null * w
    floor_gain = np.bincount(tix, weights=ll_floor, minlength=t)  # log L(radius) per update
    delta = ll - ll_floor[rows.obs_index]  # a row's gain over "not in range", >= 0
    r_obs, r_key, r_gain = _dedupe(rows.obs_index, rows.key, delta) if m else (
        rows.obs_index, rows.key, delta)

    # Merge the state's entries with the rows, grouped by (track, key).
    n_old = len(batch.keys)
    all_track = np.concatenate([np.repeat(np.arange(t), np.diff(batch.offsets)),
                                tix[r_obs]])
    all_key = np.concatenate([batch.keys, r_key])
    old_val = np.concatenate([batch.log_belief, np.zeros(len(r_key))])
    is_old = np.concatenate([np.ones(n_old, np.bool_), np.zeros(len(r_key), np.bool_)])
    gain = np.concatenate([np.zeros(n_old), r_gain])
    if len(all_key):
        codes = _pair_codes(all_track, all_key)
        # stable: a group's rows are summed in input order, whatever else is batched
        order = np.argsort(codes, kind="stable")
        start = np.flatnonzero(_first_of_run(codes[order]))
        g_track = all_track[order][start]
        g_key = all_key[order][start]
        g_gain = np.add.reduceat(gain[order], start)
        g_old = np.add.reduceat(old_val[order], start)  # only the old entry is non-zero
        g_has_old = np.logical_or.reduceat(is_old[order], start)
        score = (np.where(g_has_old, g_old, batch.floor[g_track])
                 + floor_gain[g_track] + g_gain)
        # top-K per track: best score first, ties broken by key for determinism.
        order2 = np.lexsort((g_key, -score, g_track))
        s_track = g_track[order2]
        first = _first_of_run(s_track)
        idx = np.arange(len(order2))
        rank = idx - np.maximum.accumulate(np.where(first, idx, 0))
        sel = order2[rank < config.top_k]
        new_track, new_key, new_score = g_track[sel], g_key[sel], score[sel]
    else:
        new_track = np.empty(0, np.int64)
        new_key = np.empty(0, np.int64)
        new_score = np.empty(0)

    floor = batch.floor + floor_gain
    null = batch.null_log_belief + (np.bincount(tix, weights=ll_null, minlength=t)
                                    if config.null_hypothesis else 0.0)
    # logsumexp per track over the kept candidates (+ null); best-first order gives the max.
    top = np.full(t, -np.inf)
    if len(new_track):
        firsts = _first_of_run(new_track)
        top[new_track[firsts]] = new_score[firsts]
    if config.null_hypothesis:
        top = np.maximum(top, null)
    top = np.where(np.isfinite(top), top, 0.0)  # a track with no hypothesis at all
    total = np.bincount(new_track, weights=np.exp(new_score - top[new_track]), minlength=t)
    if config.null_hypothesis:
        total = total + np.exp(null - top)
    log_z = top + np.log(np.where(total > 0.0, total, 1.0))
    sizes = np.bincount(new_track, minlength=t)
    touched = seen > 0
    # an untouched, unpruned track is already normalized: keep it bit for bit
    log_z = np.where(touched | (sizes != np.diff(batch.offsets)), log_z, 0.0)

    offsets = np.zeros(t + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    t_max = np.full(t, -np.inf)
    np.maximum.at(t_max, tix, obs.t_s)
    last_t = np.where(touched, np.fmax(batch.last_t_s, t_max), batch.last_t_s)
    return BeliefBatch(
        offsets=offsets,
        keys=new_key.astype(np.int64, copy=False),
        log_belief=np.clip(new_score - log_z[new_track], LOG_MIN, 0.0),
        null_log_belief=(np.clip(null - log_z, LOG_MIN, 0.0) if config.null_hypothesis
                         else np.zeros(t)),
        floor=np.clip(floor - log_z, LOG_MIN, -LOG_MIN),
        n_updates=batch.n_updates + count,
        last_t_s=last_t,
        version=batch.version + touched,
        has_null=config.null_hypothesis,
    )


def update_beliefs(beliefs: Sequence[TrackBelief], obs: Observations, rows: CandidateRows,
                   config: AssociationConfig, weight: FloatArray | None = None,
                   ) -> list[TrackBelief]:
    """:func:`update_batch` on a list of per-track beliefs (``obs.track_index`` indexes it)."""
    return update_batch(BeliefBatch.pack(beliefs, config), obs, rows, config,
                        weight).unpack()


@dataclass(frozen=True)
class AssociationResult:
    """The OSM match of one track, with its evidence.

    Attributes:
        best_key: OSM key of the best match (argmax of the belief), None when the
            null hypothesis wins or there is no candidate.
        probability: posterior probability of ``best_key`` (of "not in the map"
            when ``best_key`` is None; 0 with neither a candidate nor a null).
        null_probability: posterior probability of "not in the map".
        evidence: ``(key, probability)`` of the kept candidates, best first.
        n_updates: observations behind the belief.
    """

    best_key: int | None
    probability: float
    null_probability: float
    evidence: tuple[tuple[int, float], ...]
    n_updates: int


def summarize(belief: TrackBelief) -> AssociationResult:
    """Best match, its posterior and the evidence of one track's belief."""
    probs = belief.probabilities().tolist()
    logs = belief.log_belief.tolist()
    evidence = tuple(zip(belief.keys.tolist(), probs, strict=True))
    null_p = belief.null_probability
    if not probs or (belief.null_log_belief is not None
                     and belief.null_log_belief >= max(logs)):
        return AssociationResult(None, null_p, null_p, evidence, belief.n_updates)
    best = logs.index(max(logs))  # the first of ties, as np.argmax
    return AssociationResult(evidence[best][0], probs[best], null_p, evidence,
                             belief.n_updates)
