"""association_stride_s: one observation per track and clock cell stands for the cell."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import LineString, box

from pgg.errors import InvalidInput
from pgg.geo.frames import EnuFrame
from pgg.grounding import AssociationConfig, Observations
from pgg.grounding.association import update_batch
from pgg.grounding.belief import BeliefBatch, TrackBelief
from pgg.grounding.observations import CandidateRows
from pgg.grounding.osm_link import associate, stride_sample
from pgg.osm import FeatureSet, OsmMap, osm_key

KA, KB = osm_key("way", 1), osm_key("way", 2)
ROAD, FOOT = osm_key("way", 10), osm_key("way", 11)


@pytest.fixture(scope="module")
def osm_map() -> OsmMap:
    buildings = FeatureSet.from_tags("building", [KA, KB],
                                     [box(20, -5, 30, 5), box(20, 8, 30, 18)],
                                     [{"building": "yes"}] * 2)
    paths = FeatureSet.from_tags(
        "path", [ROAD, FOOT], [LineString([(-50, 30), (50, 30)]),
                               LineString([(-50, 34), (50, 34)])],
        [{"highway": "residential"}, {"highway": "footway"}])
    return OsmMap.from_features(EnuFrame(47.14, 9.52), buildings, paths)


@pytest.mark.parametrize(("track", "t", "stride", "keep", "weight"), [
    # hand-worked, cells [0, .1), [.1, .2) of the clock, the same for both tracks
    ([0, 0, 0, 1, 1], [0.0, 0.05, 0.1, 0.0, 0.12], 0.1, [0, 2, 3, 4], [2, 1, 1, 1]),
    # input order kept; a cell's earliest observation, the lower index among equal times
    ([1, 0, 1, 0, 1], [0.15, 0.1, 0.1, 0.19, 0.1], 0.1, [1, 2], [2, 3]),
    # a frame at exactly one stride opens the next cell (rounding kept out of the way)
    ([0, 0, 0], [0.3, 0.35, 0.4], 0.1, [0, 2], [2, 1]),
    # the same frames on a Unix-time clock, where a float's own rounding (1e-7 s) is
    # larger than any slack in strides: 1766000000.1 and .6 open their cells (a
    # float quotient put them in the cells before)
    ([0, 0, 0, 0], [1766000000.05, 1766000000.1, 1766000000.15, 1766000000.2], 0.1,
     [0, 1, 3], [1, 2, 1]),
    ([0, 0, 0], [1766000000.55, 1766000000.6, 1766000000.65], 0.1, [0, 1], [1, 2]),
    ([0, 0, 0], [1766000000.25, 1766000000.45, 1766000000.5], 0.25, [0, 2], [2, 1]),
])
def test_stride_sample_hand_worked(track: list[int], t: list[float], stride: float,
                                   keep: list[int], weight: list[float]) -> None:
    out = stride_sample(np.array(track, np.int64), np.array(t), stride)
    assert out is not None
    assert out[0].tolist() == keep and out[1].tolist() == weight
    assert out[1].sum() == len(track)


@pytest.mark.parametrize(("track", "t", "stride"), [
    ([0, 0, 0], [0.0, 0.05, 0.1], 0.0),  # stride 0: every observation
    ([0, 0, 1], [0.0, 0.1, 0.0], 0.1),  # one per cell already
    ([0], [0.0], 1.0),
    ([], [], 1.0),
])
def test_stride_sample_drops_nothing(track: list[int], t: list[float], stride: float) -> None:
    assert stride_sample(np.array(track, np.int64), np.array(t, np.float64), stride) is None


def test_stride_must_be_finite_and_non_negative() -> None:
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(InvalidInput, match="association_stride_s"):
            AssociationConfig.default(association_stride_s=bad)


def test_the_paper_model_counts_every_frame() -> None:
    assert AssociationConfig.paper().association_stride_s == 0.0
    assert AssociationConfig.default().association_stride_s > 0.0


def _rows_for(n_obs: int) -> CandidateRows:
    """Two candidates per observation at distances that differ by observation."""
    obs = np.repeat(np.arange(n_obs), 2)
    dist = np.concatenate([[1.0 + i, 6.0 - 0.5 * i] for i in range(n_obs)])
    return CandidateRows.build(obs, np.tile([KA, KB], n_obs), dist)


@pytest.mark.parametrize("tempering", [True, False])
def test_a_weight_counts_like_that_many_copies(tempering: bool) -> None:
    # Oracle: observation i with weight w_i folds in like w_i identical observations.
    config = AssociationConfig.default(window_tempering=tempering, window_obs_eff=2.0)
    weight = np.array([3.0, 1.0, 2.0])
    point = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, -1.0]])
    rows = _rows_for(3)
    obs = Observations.build(np.zeros(3, np.int64), [0.0, 0.1, 0.2], point)
    copies = np.repeat(np.arange(3), weight.astype(int))
    obs_rep = Observations.build(np.zeros(len(copies), np.int64),
                                 np.array([0.0, 0.1, 0.2])[copies], point[copies])
    rows_rep = CandidateRows.build(
        np.repeat(np.arange(len(copies)), 2),
        np.tile([KA, KB], len(copies)),
        rows.distance_m.reshape(3, 2)[copies].reshape(-1))
    prior = BeliefBatch.pack([TrackBelief.new(config)], config)
    got = update_batch(prior, obs, rows, config, weight).unpack()[0]
    want = update_batch(prior, obs_rep, rows_rep, config).unpack()[0]
    assert got.keys.tolist() == want.keys.tolist()
    np.testing.assert_allclose(got.log_belief, want.log_belief, rtol=1e-12, atol=1e-12)
    assert got.null_log_belief == pytest.approx(want.null_log_belief, rel=1e-12)
    assert got.n_updates == want.n_updates == 6


@pytest.mark.parametrize("bad", [np.array([1.0, 0.5]), np.array([1.0]),
                                 np.array([1.0, np.inf])])
def test_bad_weights_are_refused(bad: np.ndarray) -> None:
    config = AssociationConfig.default()
    obs = Observations.build([0, 0], [0.0, 0.1], [[0.0, 0.0], [1.0, 0.0]])
    prior = BeliefBatch.pack([TrackBelief.new(config)], config)
    with pytest.raises(InvalidInput, match="weight"):
        update_batch(prior, obs, _rows_for(2), config, bad)


@pytest.mark.parametrize("kind", ["building", "path"])
def test_strided_equals_every_frame_when_a_cell_repeats_its_frame(osm_map: OsmMap,
                                                                  kind: str) -> None:
    # 20 Hz, two frames per 0.1 s cell, the second frame a copy of the first (as
    # far as the map is concerned): thinning loses nothing, so the beliefs match
    # grounding every frame.
    n = 12
    t = 0.05 * np.arange(n) + 1e-3
    cell = np.arange(n) // 2
    cam = np.column_stack([0.3 * cell, np.zeros(n)])
    target = np.array([24.0, 2.0]) if kind == "building" else np.array([10.0, 31.0])
    point = target + np.column_stack([0.4 * np.sin(cell), 0.4 * np.cos(cell)])
    bearing = np.arctan2(point[:, 1] - cam[:, 1], point[:, 0] - cam[:, 0])
    obs = Observations.build(np.zeros(n, np.int64), t, point, np.tile(np.eye(2), (n, 1, 1)),
                             cam, bearing - 0.05, bearing + 0.05)
    every = AssociationConfig.default(association_stride_s=0.0, visibility_stride_s=0.0)
    thinned = AssociationConfig.default(association_stride_s=0.1, visibility_stride_s=0.0)
    want = associate(osm_map, kind, [TrackBelief.new(every)], obs, every)[0]  # type: ignore[arg-type]
    got = associate(osm_map, kind, [TrackBelief.new(thinned)], obs, thinned)[0]  # type: ignore[arg-type]
    assert got.keys.tolist() == want.keys.tolist() and len(want.keys)
    np.testing.assert_allclose(got.log_belief, want.log_belief, rtol=1e-9, atol=1e-9)
    assert got.n_updates == want.n_updates == n
