"""Association filter: paper model by hand, vectorized update vs a naive loop, improvements."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pgg.errors import InvalidInput
from pgg.grounding import (
    AssociationConfig,
    BeliefBatch,
    CandidateRows,
    Observations,
    TrackBelief,
    summarize,
    update_batch,
    update_beliefs,
)

PAPER = AssociationConfig.paper()
A, B, C = 4 * 11 + 1, 4 * 22 + 1, 4 * 33 + 0


def one_track(dists: list[dict[int, float]], config: AssociationConfig,
              belief: TrackBelief | None = None, **row_extra: list[object]) -> TrackBelief:
    """Run len(dists) updates of one track; dists[t] maps key -> distance at update t."""
    obs_index, keys, d = [], [], []
    for t, row in enumerate(dists):
        for k, v in row.items():
            obs_index.append(t)
            keys.append(k)
            d.append(v)
    n = len(dists)
    obs = Observations.build(np.zeros(n), np.arange(n, dtype=float), np.zeros((n, 2)))
    rows = CandidateRows.build(obs_index, keys, d, **row_extra)  # type: ignore[arg-type]
    return update_beliefs([belief or TrackBelief.new(config)], obs, rows, config)[0]


def probs(belief: TrackBelief) -> dict[int | None, float]:
    out: dict[int | None, float] = dict(zip(belief.keys.tolist(), belief.probabilities().tolist(),
                                            strict=True))
    if belief.null_log_belief is not None:
        out[None] = belief.null_probability
    return out


# ---- the paper's model, worked by hand ------------------------------------------------

def test_paper_two_candidates_three_updates_by_hand() -> None:
    # d_A = 5, 3, 12 m; d_B = 10, 1, 2 m; sigma 10 m.
    # log L_A = -(25 + 9 + 144) / 200 = -0.89 ; log L_B = -(100 + 1 + 4) / 200 = -0.525
    # P(B) = 1 / (1 + exp(-(0.89 - 0.525))) = 1 / (1 + exp(-0.365)) = 0.590249...
    b = one_track([{A: 5, B: 10}, {A: 3, B: 1}, {A: 12, B: 2}], PAPER)
    p = probs(b)
    assert p[B] == pytest.approx(1 / (1 + math.exp(-0.365)), rel=1e-12)
    assert p[A] == pytest.approx(1 - 1 / (1 + math.exp(-0.365)), rel=1e-12)
    assert summarize(b).best_key == B
    assert b.n_updates == 3 and b.version == 1 and b.last_t_s == 2.0


def test_paper_late_candidate_enters_with_out_of_range_floor() -> None:
    # Update 1: only A (5 m); B is out of range -> L(30 m) = exp(-900 / 200) = exp(-4.5).
    # log L_A = -(25 + 9 + 144) / 200 = -0.89 ; log L_B = -4.5 - (1 + 4) / 200 = -4.525
    b = one_track([{A: 5}, {A: 3, B: 1}, {A: 12, B: 2}], PAPER)
    p = probs(b)
    assert p[B] == pytest.approx(1 / (1 + math.exp(4.525 - 0.89)), rel=1e-9)
    assert summarize(b).best_key == A


def test_updates_split_over_calls_equal_one_call() -> None:
    seq = [{A: 5, B: 10}, {A: 3}, {B: 2, C: 7}]
    whole = one_track(seq, AssociationConfig.default())
    part = one_track(seq[:1], AssociationConfig.default())
    part = one_track(seq[1:2], AssociationConfig.default(), part)
    part = one_track(seq[2:], AssociationConfig.default(), part)
    assert probs(part) == pytest.approx(probs(whole), rel=1e-9)
    assert part.version == 3 and whole.version == 1


def test_distance_beyond_radius_equals_out_of_range() -> None:
    far = one_track([{A: 1.0, B: 1e12}, {A: 4.0, B: 3.0}], PAPER)
    absent = one_track([{A: 1.0}, {A: 4.0, B: 3.0}], PAPER)
    assert probs(far) == pytest.approx(probs(absent), rel=1e-12)


# ---- independent oracle: a naive per-observation loop ---------------------------------

def naive(config: AssociationConfig, n_tracks: int, track: np.ndarray, rows_obs: np.ndarray,
          rows_key: np.ndarray, rows_d: np.ndarray, rows_off: np.ndarray, cov: np.ndarray | None,
          ) -> list[dict[int | None, float]]:
    """Plain-Python Bayes over every key ever seen (no top-K), one observation at a time."""
    def kernel(q: float) -> float:
        if config.heavy_tail:
            return -(config.student_nu + 2) / 2 * math.log(1 + q / config.student_nu)
        return -q / 2

    out = []
    for g in range(n_tracks):
        score: dict[int, float] = {}
        floor = 0.0
        null = math.log(config.null_prior)
        mine = np.flatnonzero(track == g)
        # window_tempering: this call's observations of the track count as window_obs_eff
        w = min(1.0, config.window_obs_eff / len(mine)) if config.window_tempering else 1.0
        for j in mine:
            if config.mahalanobis and cov is not None:
                S = cov[j] + config.sigma_map_m ** 2 * np.eye(2)
                lam = max(np.linalg.eigvalsh(S))
                radius = min(max(config.radius_sigmas * math.sqrt(lam),
                                 min(config.min_radius_m, config.radius_m)), config.radius_m)
                q_r = radius ** 2 / lam
                Sinv = np.linalg.inv(S)
                qs = {int(k): min(float(o @ Sinv @ o), q_r) for k, o in
                      zip(rows_key[rows_obs == j], rows_off[rows_obs == j], strict=True)}
            else:
                q_r = (config.radius_m / config.sigma_m) ** 2
                qs = {int(k): min((d / config.sigma_m) ** 2, q_r) for k, d in
                      zip(rows_key[rows_obs == j], rows_d[rows_obs == j], strict=True)}
            f = w * kernel(q_r)
            for k in set(score) | set(qs):
                score[k] = score.get(k, floor) + (w * kernel(qs[k]) if k in qs else f)
            floor += f
            null += max(w * kernel(config.null_sigmas ** 2), f)
        logs = dict(score)
        if config.null_hypothesis:
            logs[None] = null  # type: ignore[index]
        if not logs:
            out.append({})
            continue
        mx = max(logs.values())
        z = sum(math.exp(v - mx) for v in logs.values())
        out.append({k: math.exp(v - mx) / z for k, v in logs.items()})
    return out


@pytest.mark.parametrize("config", [
    AssociationConfig.paper(top_k=255),
    AssociationConfig.default(top_k=255, visibility=False, path_areas=False),
    AssociationConfig.default(top_k=255, heavy_tail=False),
    AssociationConfig.default(top_k=255, null_hypothesis=False, mahalanobis=False),
    AssociationConfig.paper(top_k=255, radius_m=20.0),
], ids=["paper", "default", "gauss-mahal-null", "student-fixed", "paper-r20"])
@pytest.mark.parametrize("seed", range(4))
def test_vectorized_matches_naive_loop(config: AssociationConfig, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_tracks, n = 7, 60
    track = rng.integers(0, n_tracks, n)
    per = rng.integers(0, 6, n)
    rows_obs = np.repeat(np.arange(n), per)
    rows_key = rng.integers(0, 12, len(rows_obs)) * 4 + 1
    # unique (obs, key): the oracle has no duplicate rule
    _, first = np.unique(rows_obs * 1000 + rows_key, return_index=True)
    rows_obs, rows_key = rows_obs[first], rows_key[first]
    scale = rng.choice([3.0, 15.0, 60.0], len(rows_obs))[:, None]
    off = rng.normal(size=(len(rows_obs), 2)) * scale
    d = np.hypot(off[:, 0], off[:, 1])
    a = rng.normal(size=(n, 2, 2)) * 4
    cov = a @ a.transpose(0, 2, 1) + 0.5 * np.eye(2)
    obs = Observations(track.astype(np.int64), np.arange(n, dtype=float), rng.normal(size=(n, 2)),
                       cov)
    rows = CandidateRows(rows_obs.astype(np.int64), rows_key.astype(np.int64), d, off)
    got = update_beliefs([TrackBelief.new(config)] * n_tracks, obs, rows, config)
    want = naive(config, n_tracks, track, rows_obs, rows_key, d, off, cov)
    for g, w in zip(got, want, strict=True):
        p = probs(g)
        assert set(p) == set(w)
        for k in w:
            assert p[k] == pytest.approx(w[k], rel=1e-9, abs=1e-12)


def test_duplicate_rows_count_once_with_their_best_distance() -> None:
    dup = one_track([{A: 5.0, B: 8.0}], PAPER)
    obs = Observations.build([0], [0.0], [[0.0, 0.0]])
    rows = CandidateRows.build([0, 0, 0, 0], [A, B, A, B], [9.0, 8.0, 5.0, 30.0])
    got = update_beliefs([TrackBelief.new(PAPER)], obs, rows, PAPER)[0]
    assert probs(got) == pytest.approx(probs(dup), rel=1e-12)


def test_top_k_keeps_the_best_and_stays_normalized() -> None:
    cfg = AssociationConfig.paper(top_k=3)
    b = one_track([{4 * i + 1: float(i) for i in range(10)}], cfg)
    assert b.keys.tolist() == [1, 5, 9]
    assert b.probabilities().sum() == pytest.approx(1.0)


def test_untouched_tracks_are_unchanged() -> None:
    cfg = AssociationConfig.default()
    first = one_track([{A: 3.0, B: 9.0}], cfg)
    batch = BeliefBatch.pack([first, first], cfg)
    obs = Observations.build([1], [5.0], [[0.0, 0.0]])
    out = update_batch(batch, obs, CandidateRows.build([0], [B], [1.0]), cfg).unpack()
    assert out[0] == first
    assert out[1].version == first.version + 1 and out[1].last_t_s == 5.0


# ---- the improvements ------------------------------------------------------------------

def outlier_sequence() -> list[dict[int, float]]:
    # 9 good updates near A, then one depth outlier that lands on B.
    return [{A: 2.0, B: 15.0}] * 9 + [{A: 45.0, B: 0.0}]


def test_one_outlier_flips_the_paper_model() -> None:
    # A 50 m search radius keeps the 45 m outlier in range (at 30 m it would be clipped
    # to the out-of-range floor, which bounds what one outlier can cost).
    # by hand: A = 9 * -0.02 - 2025 / 200 = -10.305 ; B = 9 * -1.125 + 0 = -10.125 -> B
    wide = AssociationConfig.paper(radius_m=50.0)
    assert summarize(one_track(outlier_sequence(), wide)).best_key == B


@pytest.mark.parametrize("config", [AssociationConfig.default(),
                                    AssociationConfig.default(null_hypothesis=False)])
def test_heavy_tail_survives_one_outlier(config: AssociationConfig) -> None:
    res = summarize(one_track(outlier_sequence(), config))
    assert res.best_key == A and res.probability > 0.99
    gauss = summarize(one_track(outlier_sequence(), config.ablate("heavy_tail")))
    assert gauss.best_key != A


@pytest.mark.parametrize("distance_m,expect_null", [(40.0, True), (35.0, True), (2.0, False)])
def test_null_hypothesis_wins_when_nothing_is_near(distance_m: float, expect_null: bool) -> None:
    seq = [{A: distance_m, B: distance_m + 5}] * 5
    res = summarize(one_track(seq, AssociationConfig.default()))
    assert (res.best_key is None) == expect_null
    assert summarize(one_track(seq, PAPER)).best_key == A  # the paper must pick something


def test_null_with_no_candidates_at_all() -> None:
    res = summarize(one_track([{}, {}], AssociationConfig.default()))
    assert res.best_key is None and res.probability == pytest.approx(1.0)
    res = summarize(one_track([{}, {}], PAPER))
    assert res.best_key is None and res.probability == 0.0 and res.evidence == ()


def test_path_areas_subtract_half_widths() -> None:
    road, footway = A, B
    # 4 m from a residential centre line (half width 3 m) vs 3 m from a footway (1 m)
    seq = [{road: 4.0, footway: 3.0}] * 3
    kw = {"half_width_m": [3.0, 1.0] * 3}
    with_areas = summarize(one_track(seq, AssociationConfig.default(), **kw))
    without = summarize(one_track(seq, AssociationConfig.default().ablate("path_areas"), **kw))
    assert with_areas.best_key == road and without.best_key == footway


def test_mahalanobis_trusts_the_precise_axis() -> None:
    # Depth (east) is uncertain (sigma 20 m), bearing (north) precise (1 m).
    # A is 15 m east of the point, B 6 m north: Euclidean prefers B, Mahalanobis A.
    cfg = AssociationConfig.default(null_hypothesis=False)
    cov = np.array([[[400.0, 0.0], [0.0, 1.0]]])
    obs = Observations.build([0], [0.0], [[0.0, 0.0]], cov)
    rows = CandidateRows.build([0, 0], [A, B], [15.0, 6.0], [[15.0, 0.0], [0.0, 6.0]])
    maha = summarize(update_beliefs([TrackBelief.new(cfg)], obs, rows, cfg)[0])
    fixed_cfg = cfg.ablate("mahalanobis")
    fixed = summarize(update_beliefs([TrackBelief.new(fixed_cfg)], obs, rows, fixed_cfg)[0])
    assert maha.best_key == A and fixed.best_key == B


@pytest.mark.parametrize("flag", ["occluded", "bearing_miss"])
def test_visibility_penalises_flagged_candidates(flag: str) -> None:
    seq = [{A: 5.0, B: 5.0}] * 2
    kw = {flag: [True, False] * 2}
    on = summarize(one_track(seq, AssociationConfig.default(), **kw))
    off = one_track(seq, AssociationConfig.default().ablate("visibility"), **kw)
    assert on.best_key == B and on.probability > 0.9
    assert probs(off)[A] == pytest.approx(probs(off)[B])


# ---- numerical safety (property tests) -------------------------------------------------

CONFIGS = [PAPER, AssociationConfig.default(), AssociationConfig.default(top_k=2),
           AssociationConfig.default(null_hypothesis=False, sigma_map_m=1e-3)]


@settings(max_examples=150, deadline=None)
@given(
    cfg_i=st.integers(0, len(CONFIGS) - 1),
    n_tracks=st.integers(1, 4),
    data=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 5),
                            st.floats(0.0, 1e12, allow_nan=False),
                            st.floats(-1e12, 1e12), st.floats(-1e12, 1e12)), max_size=30),
    n_obs=st.integers(0, 6),
    cov_scale=st.floats(1e-12, 1e12),
)
def test_beliefs_stay_finite_and_normalized(cfg_i: int, n_tracks: int, data: list[tuple[
        int, int, float, float, float]], n_obs: int, cov_scale: float) -> None:
    cfg = CONFIGS[cfg_i]
    rows = [r for r in data if r[0] < n_obs]
    obs = Observations.build(np.arange(n_obs) % n_tracks, np.zeros(n_obs), np.zeros((n_obs, 2)),
                             np.tile(np.eye(2) * cov_scale, (n_obs, 1, 1)))
    cands = CandidateRows.build([r[0] for r in rows], [r[1] for r in rows],
                                [r[2] for r in rows], [[r[3], r[4]] for r in rows] or
                                np.zeros((0, 2)))
    beliefs = [TrackBelief.new(cfg)] * n_tracks
    for _ in range(3):
        beliefs = update_beliefs(beliefs, obs, cands, cfg)
    for b in beliefs:
        assert np.isfinite(b.log_belief).all() and math.isfinite(b.floor)
        assert len(b.keys) <= cfg.top_k
        total = b.probabilities().sum() + b.null_probability
        if len(b.keys) or cfg.null_hypothesis:
            assert total == pytest.approx(1.0, abs=1e-9)
        assert TrackBelief.from_bytes(b.to_bytes()) == b
        assert summarize(b).probability <= 1.0 + 1e-12


def test_all_equal_likelihoods_split_evenly() -> None:
    b = one_track([{A: 7.0, B: 7.0, C: 7.0}] * 4, PAPER)
    assert b.probabilities() == pytest.approx([1 / 3] * 3)


# ---- bad inputs ------------------------------------------------------------------------

@pytest.mark.parametrize("build", [
    lambda: CandidateRows.build([0], [A], [math.nan]),
    lambda: CandidateRows.build([0], [A], [math.inf]),
    lambda: CandidateRows.build([0], [A], [-1.0]),
    lambda: CandidateRows.build([0, 0], [A], [1.0, 2.0]),
    lambda: CandidateRows.build([0], [A], [1.0], offset_enu=[[math.nan, 0.0]]),
    lambda: Observations.build([0], [math.nan], [[0.0, 0.0]]),
    lambda: Observations.build([0], [0.0], [[math.nan, 0.0]]),
    lambda: Observations.build([-1], [0.0], [[0.0, 0.0]]),
    lambda: Observations.build([0], [0.0], [[0.0, 0.0]], cov_enu=[[[1.0, 2.0], [2.0, 1.0]]]),
    lambda: Observations.build([0], [0.0], [[0.0, 0.0]], az_min_rad=[0.0]),
], ids=["nan-d", "inf-d", "neg-d", "shape", "nan-off", "nan-t", "nan-p", "neg-track",
        "non-pd-cov", "half-bearing"])
def test_bad_inputs_are_rejected(build: object) -> None:
    with pytest.raises(InvalidInput):
        build()  # type: ignore[operator]


def test_index_out_of_range_and_null_mismatch_rejected() -> None:
    obs = Observations.build([3], [0.0], [[0.0, 0.0]])
    with pytest.raises(InvalidInput, match="track_index"):
        update_beliefs([TrackBelief.new(PAPER)], obs, CandidateRows.empty(), PAPER)
    obs = Observations.build([0], [0.0], [[0.0, 0.0]])
    with pytest.raises(InvalidInput, match="obs_index"):
        update_beliefs([TrackBelief.new(PAPER)], obs, CandidateRows.build([2], [A], [1.0]), PAPER)
    with pytest.raises(InvalidInput, match="null"):
        update_beliefs([TrackBelief.new(PAPER)], obs, CandidateRows.empty(),
                       AssociationConfig.default())
