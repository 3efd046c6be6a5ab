"""Path evidence of the default model, worked by hand: depth bleed mixture, window
tempering, bearing-wedge coverage and mask leaks onto touching ways."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from shapely.geometry import LineString

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame
from pgg.grounding import (
    AssociationConfig,
    CandidateRows,
    Observations,
    TrackBelief,
    candidate_rows,
    log_likelihoods,
    update_beliefs,
)
from pgg.grounding.likelihood import bleed_observations, bleed_samples
from pgg.grounding.osm_link import touching_paths, wedge_coverage
from pgg.osm import FeatureSet, OsmMap, osm_key

A, B = 4 * 11 + 1, 4 * 22 + 1
#: Gaussian, fixed sigma 10 m, no extras: the new pieces alone on the paper's kernel.
PLAIN = AssociationConfig.default(
    mahalanobis=False, heavy_tail=False, null_hypothesis=False, visibility=False,
    path_areas=False, own_path=False, depth_bleed=False, window_tempering=False,
    path_wedge=False, mask_leak=False)


def deg(*values: float) -> np.ndarray:
    return np.radians(np.asarray(values, dtype=np.float64))


# ---- depth bleed ------------------------------------------------------------------

def test_bleed_samples_by_hand() -> None:
    # b ~ U(0.3, 0.8) in 2 slices: edges 0.3, 0.55, 0.8; midpoints 0.425, 0.675
    cfg = AssociationConfig.default(bleed_prob=0.3, bleed_samples=2)
    scale, log_w, sd = bleed_samples(cfg)
    assert scale == pytest.approx([1.0, 1 / 0.425, 1 / 0.675], rel=1e-12)
    assert np.exp(log_w) == pytest.approx([0.7, 0.15, 0.15], rel=1e-12)
    # spread of 1/b over each slice: (1/lo - 1/hi) / sqrt(12)
    assert sd == pytest.approx([0.0, (1 / 0.3 - 1 / 0.55) / math.sqrt(12),
                                (1 / 0.55 - 1 / 0.8) / math.sqrt(12)], rel=1e-12)


def test_bleed_observations_move_along_the_ray() -> None:
    cfg = AssociationConfig.default(bleed_samples=2)
    obs = Observations.build([0], [0.0], [[10.0, 0.0]], [np.diag([1.0, 4.0])],
                             [[0.0, 0.0]], [0.0], [0.1])
    out = bleed_observations(obs, cfg)
    assert len(out) == 3 and out.track_index.tolist() == [0, 0, 0]
    s1 = 1 / 0.425
    sd1 = (1 / 0.3 - 1 / 0.55) / math.sqrt(12)
    assert out.point_enu[1] == pytest.approx([10 * s1, 0.0])
    # s^2 Sigma plus the slice's spread (sd * range)^2 along the ray (east)
    assert out.cov_enu is not None
    assert out.cov_enu[1] == pytest.approx(np.array([[s1 ** 2 + (10 * sd1) ** 2, 0.0],
                                                     [0.0, 4 * s1 ** 2]]), rel=1e-12)
    with pytest.raises(InvalidInput, match="camera"):
        bleed_observations(Observations.build([0], [0.0], [[1.0, 0.0]]), cfg)


def test_bleed_mixture_log_likelihoods_by_hand() -> None:
    cfg = AssociationConfig.default(
        mahalanobis=False, heavy_tail=False, null_hypothesis=True, visibility=False,
        path_areas=False, path_wedge=False, mask_leak=False, bleed_samples=2)
    obs = Observations.build([0], [0.0], [[10.0, 0.0]], None, [[0.0, 0.0]])
    # A 5 m from the observed point; B on the point moved to slice 2
    rows = CandidateRows.build([0, 0], [A, B], [5.0, 0.0], depth_sample=[0, 2])
    ll, floor, null = log_likelihoods(obs, rows, cfg)
    assert ll == pytest.approx([math.log(0.7) - 25 / 200, math.log(0.15)], rel=1e-12)
    # every hypothesis has the same Gaussian floor (100 m / 10 m)^2; the best weight is 0.7
    assert floor == pytest.approx([math.log(0.7) - 50.0])
    assert null == pytest.approx([math.log(0.7) - 4.5])  # 3 sigma, weighted like hypothesis 0
    with pytest.raises(InvalidInput, match="depth_bleed"):
        log_likelihoods(obs, rows, cfg.ablate("depth_bleed"))


def test_bled_point_does_not_outvote_the_farther_way() -> None:
    # Way A lies 40 m ahead, way B 20 m ahead on the same ray, 30 m apart. Two good depths
    # put the point on A; three bled ones (depth x 0.5) on B. Sigma 10 m, Gaussian.
    cfg = AssociationConfig.default(
        mahalanobis=False, heavy_tail=False, null_hypothesis=False, visibility=False,
        path_areas=False, path_wedge=False, mask_leak=False, window_tempering=False,
        bleed_samples=4)
    obs = Observations.build(np.zeros(5), np.arange(5.0), [[40, 0]] * 2 + [[20, 0]] * 3,
                             None, np.zeros((5, 2)))
    obs_i, keys, d = np.repeat(np.arange(5), 2), [A, B] * 5, [0, 30] * 2 + [30, 0] * 3
    plain = update_beliefs([TrackBelief.new(cfg)], obs, CandidateRows.build(obs_i, keys, d),
                           cfg.ablate("depth_bleed"))[0]
    # Plain: 2 x 4.5 for A, 3 x 4.5 for B: log-odds A:B = -4.5, B wins.
    assert dict(zip(plain.keys.tolist(), plain.probabilities().tolist(), strict=True))[A] == \
        pytest.approx(1 / (1 + math.exp(4.5)), rel=1e-12)
    # Mixture: each bled point, moved along the ray to bleed slice 3 (b = 0.5625), lands on A.
    rows = CandidateRows.build(np.r_[obs_i, [2, 3, 4]], np.r_[keys, [A, A, A]],
                               np.r_[d, [0, 0, 0]], depth_sample=np.r_[np.zeros(10), [3, 3, 3]])
    mix = update_beliefs([TrackBelief.new(cfg)], obs, rows, cfg)[0]
    # good updates: A - B = 4.5 each; bled: A = log(0.3 / 4) beats log 0.7 - 4.5, B = log 0.7
    lo = 2 * 4.5 + 3 * (math.log(0.075) - math.log(0.7))
    assert dict(zip(mix.keys.tolist(), mix.probabilities().tolist(), strict=True))[A] == \
        pytest.approx(1 / (1 + math.exp(-lo)), rel=1e-9)
    assert lo > 0  # A wins


# ---- window tempering ----------------------------------------------------------------

def test_window_tempering_by_hand() -> None:
    # 20 updates of one track in one call, A at 0 m, B at 10 m: each favours A by 0.5.
    n = 20
    obs = Observations.build(np.zeros(n), np.arange(float(n)), np.zeros((n, 2)))
    rows = CandidateRows.build(np.repeat(np.arange(n), 2), [A, B] * n, [0.0, 10.0] * n)
    raw = update_beliefs([TrackBelief.new(PLAIN)], obs, rows, PLAIN)[0]
    cfg = AssociationConfig.default(**{**{k: getattr(PLAIN, k) for k in (
        "mahalanobis", "heavy_tail", "null_hypothesis", "visibility", "path_areas", "own_path",
        "depth_bleed", "path_wedge", "mask_leak")}, "window_tempering": True,
        "window_obs_eff": 10.0})
    tempered = update_beliefs([TrackBelief.new(cfg)], obs, rows, cfg)[0]
    p_raw = dict(zip(raw.keys.tolist(), raw.probabilities().tolist(), strict=True))
    p_t = dict(zip(tempered.keys.tolist(), tempered.probabilities().tolist(), strict=True))
    assert p_raw[A] == pytest.approx(1 / (1 + math.exp(-10.0)), rel=1e-12)
    assert p_t[A] == pytest.approx(1 / (1 + math.exp(-5.0)), rel=1e-12)  # 20 -> 10 updates
    # a track with fewer observations than window_obs_eff is not tempered
    few = update_beliefs([TrackBelief.new(cfg)], Observations.build(
        np.zeros(4), np.arange(4.0), np.zeros((4, 2))), CandidateRows.build(
        np.repeat(np.arange(4), 2), [A, B] * 4, [0.0, 10.0] * 4), cfg)[0]
    assert dict(zip(few.keys.tolist(), few.probabilities().tolist(), strict=True))[A] == \
        pytest.approx(1 / (1 + math.exp(-2.0)), rel=1e-12)


# ---- bearing wedge -------------------------------------------------------------------

@pytest.mark.parametrize(("a", "f", "shrink", "want"), [
    ((0, 10), (5, 20), 0.0, 0.5),
    ((0, 10), (5, 20), 2.5, 0.5),  # A -> [2.5, 7.5], F covers [5, 7.5]
    ((0, 10), (-30, 30), 0.0, 1.0),
    ((0, 10), (20, 30), 0.0, 0.0),
    ((350, 10), (0, 30), 0.0, 0.5),  # A wraps through 0
    ((0, 10), (355, 362.5), 0.0, 0.25),  # F wraps: covers [0, 2.5]
    ((0, 10), (100, 100 + 360), 0.0, 1.0),  # full circle
    ((0, 4), (20, 30), 2.5, 1.0),  # A shrinks to nothing: no information
])
def test_wedge_coverage_by_hand(a: tuple[float, float], f: tuple[float, float], shrink: float,
                                want: float) -> None:
    got = wedge_coverage(deg(a[0]), deg(a[1]), deg(f[0]), deg(f[1]), np.radians(shrink))
    assert got == pytest.approx([want], abs=1e-12)


def test_wedge_penalty_in_the_likelihood() -> None:
    cfg = AssociationConfig.default(
        mahalanobis=False, heavy_tail=False, null_hypothesis=False, visibility=False,
        path_areas=False, depth_bleed=False, mask_leak=False, wedge_penalty=0.1)
    obs = Observations.build([0], [0.0], [[0.0, 0.0]])
    rows = CandidateRows.build([0, 0], [A, B], [0.0, 0.0], wedge_coverage=[1.0, 0.25])
    ll, _, _ = log_likelihoods(obs, rows, cfg)
    assert ll == pytest.approx([0.0, 0.75 * math.log(0.1)], rel=1e-12)
    ll_off, _, _ = log_likelihoods(obs, rows, cfg.ablate("path_wedge"))
    assert ll_off == pytest.approx([0.0, 0.0])


# ---- mask leaks onto touching ways ----------------------------------------------------

ROAD, WALK, FAR = (osm_key("way", i) for i in (10, 11, 12))


@pytest.fixture(scope="module")
def street() -> OsmMap:
    # a road (6 m wide: surface y in [97, 103]), its sidewalk (2 m: [103.5, 105.5]),
    # and a footway 20 m north (its surface 14.5 m from the sidewalk's)
    paths = FeatureSet.from_tags(
        "path", [ROAD, WALK, FAR], [LineString([(-50, 100), (50, 100)]),
                                    LineString([(-50, 104.5), (50, 104.5)]),
                                    LineString([(-50, 121), (50, 121)])],
        [{"highway": "residential"}, {"highway": "footway"}, {"highway": "footway"}])
    buildings = FeatureSet.from_tags("building", [], [], [])
    return OsmMap.from_features(EnuFrame(47.14, 9.52), buildings, paths)


def test_touching_paths(street: OsmMap) -> None:
    ptr, nb = touching_paths(street.paths, 1.0)
    assert ptr.tolist() == [0, 1, 2, 2] and nb.tolist() == [1, 0]
    assert touching_paths(street.paths, 0.1)[1].tolist() == []  # 0.5 m apart
    assert touching_paths(street.paths, 1.0)[0] is ptr  # cached


def test_leaked_rows_stand_for_the_touching_way(street: OsmMap) -> None:
    cfg = AssociationConfig.default(depth_bleed=False, path_wedge=False, min_radius_m=2.0,
                                    radius_m=5.0)
    # a detection right on the road, far from the sidewalk's search disc
    obs = Observations.build([0], [0.0], [[0.0, 99.0]], [np.eye(2) * 0.01], [[0.0, 80.0]],
                             [1.0], [2.0])
    rows = candidate_rows(street, "path", obs, cfg)
    assert rows.leaked is not None
    got = {(int(k), bool(v)) for k, v in zip(rows.key, rows.leaked, strict=True)}
    assert got == {(ROAD, False), (WALK, True)}
    ll, _, _ = log_likelihoods(obs, rows, cfg)
    direct = ll[~rows.leaked][0]
    assert ll[rows.leaked][0] == pytest.approx(max(direct + math.log(0.2), float(
        log_likelihoods(obs, rows, cfg)[1][0])), rel=1e-12)
    assert candidate_rows(street, "path", obs, cfg.ablate("mask_leak")).leaked is None


def test_rows_keep_the_depth_hypotheses_they_were_measured_from(street: OsmMap) -> None:
    # the scoring reuses the candidate query's hypotheses: the same bits as computing
    # them again
    cfg = AssociationConfig.default(path_wedge=False, min_radius_m=2.0, radius_m=5.0)
    obs = Observations.build([0, 0, 1], [0.0, 0.1, 0.0],
                             [[0.0, 99.0], [1.0, 102.0], [3.0, 118.0]],
                             [np.eye(2) * 0.3] * 3, [[0.0, 80.0]] * 3, [1.0] * 3, [2.0] * 3)
    rows = candidate_rows(street, "path", obs, cfg)
    assert rows.depth_sample is not None and rows.hypotheses is not None
    assert rows.hypotheses.point_enu.tobytes() == bleed_observations(obs, cfg).point_enu.tobytes()
    bare = dataclasses.replace(rows, hypotheses=None)
    for got, want in zip(log_likelihoods(obs, rows, cfg), log_likelihoods(obs, bare, cfg),
                         strict=True):
        assert got.tobytes() == want.tobytes()
