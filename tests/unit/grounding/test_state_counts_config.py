"""Serialized state size and round trips, track counts, config registry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pgg.errors import InvalidInput
from pgg.grounding import (
    CONFIGS,
    IMPROVEMENTS,
    AssociationConfig,
    CandidateRows,
    Observations,
    TrackBelief,
    config_by_name,
    count_tracks,
    kalman_init,
    kalman_step,
    update_beliefs,
)


def full_belief(config: AssociationConfig) -> TrackBelief:
    rng = np.random.default_rng(0)
    obs = Observations.build(np.zeros(20), np.arange(20.0), rng.normal(size=(20, 2)))
    rows = CandidateRows.build(np.repeat(np.arange(20), 15),
                               (rng.integers(0, 2**33, 300) * 4 + 1), rng.uniform(0, 50, 300))
    return update_beliefs([TrackBelief.new(config)], obs, rows, config)[0]


@pytest.mark.parametrize("config", [AssociationConfig.paper(), AssociationConfig.default()])
def test_track_state_under_2_kb_and_round_trips(config: AssociationConfig) -> None:
    belief = full_belief(config)
    assert len(belief.keys) == config.top_k
    kalman = kalman_step(kalman_init(0.0, [1.0, 2.0]), 1.0, [2.0, 2.5])
    blob = belief.to_bytes() + kalman.to_bytes()
    assert len(belief.to_bytes()) == 40 + 16 * config.top_k
    assert len(blob) <= 2048
    assert TrackBelief.from_bytes(belief.to_bytes()) == belief
    as_json = json.dumps({"belief": belief.to_dict(), "kalman": kalman.to_dict()})
    assert len(as_json) <= 2048
    assert TrackBelief.from_dict(json.loads(as_json)["belief"]) == belief


@pytest.mark.parametrize("data", [b"", b"\x02" + bytes(39), TrackBelief.new(
    AssociationConfig.paper()).to_bytes() + b"x"])
def test_corrupt_belief_bytes_rejected(data: bytes) -> None:
    with pytest.raises(InvalidInput):
        TrackBelief.from_bytes(data)


def test_belief_validation() -> None:
    with pytest.raises(InvalidInput, match="unique"):
        TrackBelief(np.array([1, 1]), np.array([0.0, 0.0]), None, 0.0)
    with pytest.raises(InvalidInput, match="finite"):
        TrackBelief(np.array([1]), np.array([-np.inf]), None, 0.0)
    with pytest.raises(InvalidInput):
        TrackBelief.from_dict({"keys": [1]})


# ---- counts ----------------------------------------------------------------------------

def test_counts_unique_tracks_per_label_per_window() -> None:
    labels = ["car", "car", "car", "person", "car", "person", "car"]
    tracks = ["c1", "c1", "c2", "p1", "c1", "p1", "c3"]
    window = [0, 0, 0, 0, 1, 1, 1]
    counts = count_tracks(labels, tracks, window)
    assert counts.as_dict(0) == {"car": 2, "person": 1}
    assert counts.as_dict(1) == {"car": 2, "person": 1}
    assert counts.window.tolist() == [0, 0, 1, 1]
    assert count_tracks([], []).count.tolist() == []
    assert count_tracks(["car"] * 3, [7, 7, 8]).as_dict() == {"car": 2}


def test_counts_reject_unknown_labels_and_lengths() -> None:
    with pytest.raises(InvalidInput, match=r"unknown label 'unicorn'; valid: .*car"):
        count_tracks(["car", "unicorn"], ["a", "b"])
    with pytest.raises(InvalidInput, match="track_ids"):
        count_tracks(["car"], ["a", "b"])
    assert count_tracks(["tank"], ["t"], valid_labels={"tank"}).as_dict() == {"tank": 1}


# ---- config ----------------------------------------------------------------------------

def test_registry_and_ablation() -> None:
    assert config_by_name("paper") == AssociationConfig.paper()
    assert set(CONFIGS) == {"paper", "default"} | {f"default-no-{n}" for n in IMPROVEMENTS}
    for name in IMPROVEMENTS:
        cfg = config_by_name(f"default-no-{name}")
        assert getattr(cfg, name) is False
        assert all(getattr(cfg, o) for o in IMPROVEMENTS if o != name)
    with pytest.raises(InvalidInput, match="valid: paper, default"):
        config_by_name("bogus")
    with pytest.raises(InvalidInput, match="valid: mahalanobis"):
        AssociationConfig.default().ablate("bogus")
    assert json.dumps(AssociationConfig.default().to_dict())


@pytest.mark.parametrize("kwargs", [
    {"model": "paper", "mahalanobis": True}, {"model": "other"}, {"sigma_m": 0.0},
    {"radius_m": float("nan")}, {"top_k": 0}, {"occluded_penalty": 0.0},
    {"bearing_penalty": 1.5},
])
def test_bad_config_rejected(kwargs: dict[str, object]) -> None:
    with pytest.raises(InvalidInput):
        AssociationConfig(**kwargs)  # type: ignore[arg-type]


def test_counts_match_a_brute_force_count() -> None:
    """Against counting by hand: for every (window, label), the number of distinct
    track ids among its detections; rows sorted by window, then label."""
    rng = np.random.default_rng(3)
    names = ["car", "person", "bicycle", "dog"]
    for n in (1, 7, 300):
        labels = [names[i] for i in rng.integers(0, len(names), n)]
        tracks = [f"t{i}" for i in rng.integers(0, 12, n)]
        window = rng.integers(0, 4, n).tolist()
        counts = count_tracks(labels, tracks, window)
        expected = {}
        for w in sorted(set(window)):
            for lab in sorted(set(labels)):
                ids = {t for t, la, wi in zip(tracks, labels, window, strict=True)
                       if la == lab and wi == w}
                if ids:
                    expected[(w, lab)] = len(ids)
        got = {(int(w), lab): int(c)
               for w, lab, c in zip(counts.window, counts.label, counts.count, strict=True)}
        assert got == expected
        assert list(got) == list(expected)  # the same (window, label) order
        assert counts.window.dtype == np.int64 and counts.count.dtype == np.int64
