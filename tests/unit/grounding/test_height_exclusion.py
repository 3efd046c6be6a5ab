"""Ground height of path points and the exclusion of co-visible tracks, worked by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pgg.demo import SAMPLE
from pgg.errors import InvalidInput
from pgg.grounding import AssociationConfig, CandidateRows, Observations, TrackBelief
from pgg.grounding import window as win
from pgg.grounding.config import IMPROVEMENTS, config_by_name
from pgg.grounding.exclusion import covisible_pairs, exclude
from pgg.grounding.likelihood import bleed_observations, height_log_likelihood, log_likelihoods
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.sim import read_recording

A, B = 4 * 11 + 1, 4 * 22 + 1
#: Gaussian, fixed sigma 10 m, radius 100 m, a null hypothesis and the height term only.
HEIGHT = AssociationConfig.default(
    mahalanobis=False, heavy_tail=False, null_hypothesis=True, visibility=False,
    path_areas=False, own_path=False, depth_bleed=False, window_tempering=False,
    path_wedge=False, mask_leak=False, ground_height=True, height_sigma_m=0.5,
    ground_slope=0.05, height_null_weight=0.5, height_null_span_m=20.0,
    foot_hidden_prob=0.3, foot_hidden_span_m=10.0)


# ---- ground height ---------------------------------------------------------------

def test_height_log_likelihood_by_hand() -> None:
    # range 10 m: var = 0.5^2 + (0.05 * 10)^2 = 0.5 m^2
    # h = 1 m: log N = -ln(2 pi 0.5) / 2 - 1 / (2 * 0.5) = -1.572365
    # null: ln(0.5 * e^-1.572365 + 0.5 / 20) = -2.049674
    ground, null = height_log_likelihood(np.array([1.0, -6.0]), np.array([10.0, 10.0]), HEIGHT)
    assert ground[0] == pytest.approx(-1.5723649429247, abs=1e-9)
    assert null[0] == pytest.approx(-2.0496740283644392, abs=1e-9)
    # h = -6 m: log N = -0.572365 - 36; the null is the false-positive floor ln(0.025)
    assert ground[1] == pytest.approx(-36.5723649429247, abs=1e-9)
    assert null[1] == pytest.approx(-3.6888794541139336, abs=1e-9)


def _obs(height: float) -> Observations:
    return Observations.build([0], [0.0], [[10.0, 0.0]], camera_enu=[[0.0, 0.0]],
                              height_m=[height], camera_height_m=[1.2])


def test_height_terms_in_log_likelihoods() -> None:
    rows = CandidateRows.build([0], [A], [0.0])
    ll, floor, null = log_likelihoods(_obs(1.0), rows, HEIGHT)
    # candidate on the point: kernel 0 plus log N(1 m)
    assert ll[0] == pytest.approx(-1.5723649429247, abs=1e-9)
    # out of range: -(100 / 10)^2 / 2 = -50, plus the same height term
    assert floor[0] == pytest.approx(-51.5723649429247, abs=1e-9)
    # null: -3^2 / 2 = -4.5 plus the null's height mixture
    assert null[0] == pytest.approx(-4.5 - 2.0496740283644392, abs=1e-9)


def test_a_point_far_below_the_ground_prefers_the_null() -> None:
    rows = CandidateRows.build([0], [A], [0.0])
    ll, _, null = log_likelihoods(_obs(-6.0), rows, HEIGHT)
    assert ll[0] == pytest.approx(-36.5723649429247, abs=1e-9)
    assert null[0] == pytest.approx(-4.5 - 3.6888794541139336, abs=1e-9)
    assert null[0] > ll[0]
    off = log_likelihoods(_obs(-6.0), rows, HEIGHT.ablate("ground_height"))
    assert off[0][0] == pytest.approx(0.0) and off[2][0] == pytest.approx(-4.5)


def test_no_heights_no_height_term() -> None:
    obs = Observations.build([0], [0.0], [[10.0, 0.0]], camera_enu=[[0.0, 0.0]])
    ll, _, null = log_likelihoods(obs, CandidateRows.build([0], [A], [0.0]), HEIGHT)
    assert ll[0] == 0.0 and null[0] == pytest.approx(-4.5)


def test_bleed_hypotheses_move_the_height_along_the_ray() -> None:
    # one slice: b = 0.55, the point moved to 1 / 0.55 of its range; its height too:
    # 1.2 + (0.2 - 1.2) / 0.55 = -0.618182 m
    cfg = AssociationConfig.default(bleed_samples=1)
    out = bleed_observations(_obs(0.2), cfg)
    assert out.height_m is not None and out.camera_height_m is not None
    assert out.height_m == pytest.approx([0.2, -0.6181818181818182], abs=1e-12)
    assert out.camera_height_m.tolist() == [1.2, 1.2]


def test_heights_are_checked() -> None:
    with pytest.raises(InvalidInput, match="both heights"):
        Observations.build([0], [0.0], [[1.0, 0.0]], height_m=[0.0])
    with pytest.raises(InvalidInput, match=r"height_m.*shape"):
        Observations.build([0], [0.0], [[1.0, 0.0]], height_m=[0.0, 1.0],
                           camera_height_m=[1.2])
    with pytest.raises(InvalidInput, match="height_null_weight"):
        AssociationConfig.default(height_null_weight=1.0)
    with pytest.raises(InvalidInput, match="ground_slope"):
        AssociationConfig.default(ground_slope=-0.1)


# ---- exclusion of co-visible tracks ------------------------------------------------

def test_covisible_pairs_by_hand() -> None:
    # frame 0: tracks 0, 1; frame 1: tracks 2, 0; frame 2: track 2 alone
    pairs = covisible_pairs([0, 1, 2, 0, 2], [0.0, 0.0, 0.05, 0.05, 0.1])
    assert pairs.tolist() == [[0, 1], [0, 2]]
    assert covisible_pairs([0, 0], [0.0, 0.05]).shape == (0, 2)
    assert covisible_pairs([], []).shape == (0, 2)


def _belief(keys: list[int], probs: list[float], null: float | None = None) -> TrackBelief:
    return TrackBelief(np.array(keys, np.int64), np.log(np.array(probs)),
                       None if null is None else math.log(null), -20.0)


def test_strict_exclusion_two_tracks_by_hand() -> None:
    # X: A 0.9, B 0.1; Y: A 0.8, B 0.2. Y' ∝ (0.8 * 0.1, 0.2 * 0.9) = (0.08, 0.18);
    # X' ∝ (0.9 * 0.2, 0.1 * 0.8) = (0.18, 0.08): normalized 0.692308 / 0.307692
    x, y = _belief([A, B], [0.9, 0.1]), _belief([A, B], [0.8, 0.2])
    ex, ey = exclude([x, y], [[0, 1]], split_prob=0.0)
    assert dict(zip(ex.keys.tolist(), ex.probabilities(), strict=True)) == pytest.approx(
        {A: 0.18 / 0.26, B: 0.08 / 0.26})
    assert dict(zip(ey.keys.tolist(), ey.probabilities(), strict=True)) == pytest.approx(
        {A: 0.08 / 0.26, B: 0.18 / 0.26})
    assert ey.keys.tolist() == [B, A]  # best first
    assert (ex.n_updates, ex.version, ex.last_t_s) == (x.n_updates, x.version, x.last_t_s)


def test_exclusion_keeps_the_null_and_shifts_the_floor() -> None:
    # split 0.1: X: A 0.9, null 0.1; Y: A 0.6, null 0.4.
    # Y' ∝ (0.6 (1 - 0.9 * 0.9), 0.4) = (0.114, 0.4), sum 0.514
    # X' ∝ (0.9 (1 - 0.9 * 0.6), 0.1) = (0.414, 0.1), sum 0.514
    x, y = _belief([A], [0.9], 0.1), _belief([A], [0.6], 0.4)
    ex, ey = exclude([x, y], np.array([[0, 1]]), split_prob=0.1)
    assert ey.probabilities()[0] == pytest.approx(0.114 / 0.514)
    assert ey.null_probability == pytest.approx(0.4 / 0.514)
    assert ex.probabilities()[0] == pytest.approx(0.414 / 0.514)
    assert ey.floor == pytest.approx(-20.0 - math.log(0.514))


def test_exclusion_leaves_unpaired_and_disjoint_tracks() -> None:
    x, y, z = _belief([A], [1.0]), _belief([B], [1.0]), _belief([A], [1.0])
    out = exclude([x, y, z], [[0, 1]], split_prob=0.1)
    assert out[0] is x and out[1] is y and out[2] is z
    with pytest.raises(InvalidInput, match="mask_split_prob"):
        exclude([x], [], split_prob=1.0)


def test_new_switches_are_registered() -> None:
    for name in ("ground_height", "exclusive_masks"):
        assert name in IMPROVEMENTS
        assert getattr(config_by_name(f"default-no-{name}"), name) is False
        assert getattr(AssociationConfig.default(), name) is True
        assert getattr(AssociationConfig.paper(), name) is False


# ---- facade foot -----------------------------------------------------------------

def test_hidden_foot_mixture_by_hand() -> None:
    # range 10 m, var 0.5 m^2. h = 2 m: log N = -0.572365 - 4 = -4.572365;
    # hidden (0.3 over [0, 10] m): ln(0.7 * 0.010337 + 0.03) = ln(0.037236) = -3.290548
    # h = -2 m: only the Gaussian part, ln(0.7) - 4.572365
    ground, _ = height_log_likelihood(np.array([2.0, -2.0]), np.array([10.0, 10.0]), HEIGHT,
                                      hidden_prob=0.3, hidden_span_m=10.0)
    assert ground[0] == pytest.approx(math.log(0.7 * math.exp(-4.5723649429247) + 0.03),
                                      abs=1e-9)
    assert ground[0] == pytest.approx(-3.290548, abs=1e-6)
    assert ground[1] == pytest.approx(math.log(0.7) - 4.5723649429247, abs=1e-9)


def test_foot_heights_are_only_scored_under_facade_foot() -> None:
    obs = Observations.build([0], [0.0], [[10.0, 0.0]], camera_enu=[[0.0, 0.0]],
                             height_m=[2.0], camera_height_m=[1.2], height_is_foot=True)
    rows = CandidateRows.build([0], [A], [0.0])
    cfg = HEIGHT.ablate("ground_height")  # the foot term does not need ground_height
    ll, _, _ = log_likelihoods(obs, rows, cfg)
    assert ll[0] == pytest.approx(math.log(0.7 * math.exp(-4.5723649429247) + 0.03), abs=1e-9)
    assert log_likelihoods(obs, rows, cfg.ablate("facade_foot"))[0][0] == 0.0


def test_foot_heights_level_camera_by_hand() -> None:
    from pgg.geo import CameraModel
    from pgg.grounding.window import foot_heights

    cam = CameraModel(2000, 1000, 1000.0, 1000.0, 1000.0, 500.0)
    # optical (x right, y down, z forward) -> body (x forward, y left, z up)
    body_from_cam = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    level = np.eye(3)[None].repeat(2, axis=0)
    # bottom row 120 px below the centre at z 10 m: 1.2 - 10 * 120 / 1000 = 0 m;
    # 20 px below at z 10 m: 1.2 - 0.2 = 1.0 m (foot hidden, 1 m up)
    boxes = np.array([[900.0, 100.0, 1100.0, 620.0], [500.0, 100.0, 700.0, 520.0]])
    h = foot_heights(cam, body_from_cam, level, boxes, np.array([10.0, 10.0]),
                     np.array([1.2, 1.2]))
    assert h == pytest.approx([0.0, 1.0], abs=1e-9)


def test_exclusion_of_three_tracks_multiplies() -> None:
    # Y (A 0.5, B 0.5) co-visible with X1 (A 0.5) and X2 (A 0.5, B 0.5), strict:
    # Y' ∝ (0.5 * 0.5 * 0.5, 0.5 * 1 * 0.5) = (0.125, 0.25) -> A 1/3, B 2/3
    y = _belief([A, B], [0.5, 0.5])
    x1, x2 = _belief([A], [0.5], 0.5), _belief([A, B], [0.5, 0.5])
    out = exclude([y, x1, x2], [[0, 1], [0, 2]], split_prob=0.0)
    assert dict(zip(out[0].keys.tolist(), out[0].probabilities(), strict=True)) == pytest.approx(
        {A: 1 / 3, B: 2 / 3})


def _pairs_by_brute_force(tracks: list[int], frames: list[int]) -> list[list[int]]:
    by_frame: dict[int, set[int]] = {}
    for t, f in zip(tracks, frames, strict=True):
        by_frame.setdefault(f, set()).add(t)
    pairs = {(a, b) for members in by_frame.values() for a in members for b in members if a < b}
    return [list(p) for p in sorted(pairs)]


@pytest.mark.parametrize("seed", range(20))
def test_covisible_pairs_are_those_of_each_frame(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    tracks = rng.integers(0, int(rng.integers(1, 60)), n).tolist()
    frames = rng.integers(0, int(rng.integers(1, 20)), n).tolist()
    pairs = covisible_pairs(tracks, np.array(frames) * 0.05)
    assert pairs is not None and pairs.dtype == np.int64
    assert pairs.tolist() == _pairs_by_brute_force(tracks, frames)


def test_the_cap_counts_distinct_pairs() -> None:
    # 2,000 frames of the same 17 facades: 136 distinct pairs, 272,000 frame by frame
    tracks, frames = list(range(17)) * 2000, np.repeat(np.arange(2000), 17)
    pairs = covisible_pairs(tracks, frames, max_pairs=1000)
    assert pairs is not None and len(pairs) == 136
    # 100 frames of 10 tracks each, all different: 4,500 distinct pairs
    tracks, frames = list(range(1000)), np.repeat(np.arange(100), 10)
    assert len(covisible_pairs(tracks, frames, max_pairs=4500)) == 4500  # type: ignore[arg-type]
    assert covisible_pairs(tracks, frames, max_pairs=4499) is None
    assert covisible_pairs(list(range(100)), [0] * 100, max_pairs=4949) is None  # one frame


@pytest.mark.parametrize("max_pairs", [1, 7, 50, 10_000])
def test_runs_of_frames_merge_to_the_same_pairs(max_pairs: int) -> None:
    rng = np.random.default_rng(max_pairs)
    tracks = rng.integers(0, 30, 400).tolist()
    frames = rng.integers(0, 40, 400).tolist()
    want = _pairs_by_brute_force(tracks, frames)
    got = covisible_pairs(tracks, frames, max_pairs=max(max_pairs, len(want)))
    assert got is not None and got.tolist() == want


def test_a_window_of_thousands_of_one_box_tracks_is_grounded_without_exclusion() -> None:
    """Each building box its own track (a robot numbering detections, not objects):
    two frames of 800 make 639,200 pairs, which the dense co-visibility matrix of
    the tracks (1600 x 1600 here; 60,000 x 60,000, 27 GiB, at the schema's caps)
    held before. The window is grounded; its tracks are counted as left out."""
    window = read_recording(SAMPLE).windows[0]
    frames = list(window.frames)
    box = next(d for f in frames for d in f.detections if d.label == "building")
    for f in (0, 1):
        dets = [box.model_copy(update={"track_id": f"b{f}-{k}"}) for k in range(800)]
        frames[f] = frames[f].model_copy(update={"detections": dets})
    crowded = window.model_copy(update={"frames": frames})
    result, state = win.ground_window(load_map(BUNDLED_MAP), crowded, win.RecordingState())
    assert result.skipped["building_tracks_without_exclusion"] >= 1600
    assert sum(name.startswith("building:b") for name in state.beliefs) == 1600
    # the sample's own window keeps its exclusion
    plain, _ = win.ground_window(load_map(BUNDLED_MAP), window, win.RecordingState())
    assert "building_tracks_without_exclusion" not in plain.skipped
