"""Percentile bootstrap over windows against scipy.stats.bootstrap and hand-worked cases."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import bootstrap

from pgg.errors import InvalidInput
from pgg.eval import (
    WindowCounts,
    bootstrap_ci,
    f1_score,
    f1_with_ci,
    subset_accuracy,
    subset_accuracy_with_ci,
)

FloatArray = npt.NDArray[np.float64]

# Both sides use B = 20000 but different random streams. The percentile estimates
# then differ by Monte-Carlo noise only: SE of a 2.5 % quantile ~ sqrt(.025*.975/B)
# / density ~ 5e-4 for these data, so 5e-3 is ~7 SE of the difference.
B = 20_000
MC_TOL = 5e-3


def micro_f1_oracle(tp: FloatArray, fp: FloatArray, fn: FloatArray,
                    axis: int = -1) -> FloatArray:
    """Pooled F1, written independently of pgg (scipy statistic signature)."""
    t, p, n = tp.sum(axis=axis), fp.sum(axis=axis), fn.sum(axis=axis)
    return np.asarray(2 * t / (2 * t + p + n), dtype=np.float64)


def random_windows(seed: int, w: int) -> tuple[list[set[int]], list[set[int]]]:
    rng = np.random.default_rng(seed)
    preds, truths = [], []
    for _ in range(w):
        truth = set(rng.choice(30, size=rng.integers(0, 6), replace=False).tolist())
        kept = {x for x in truth if rng.random() < 0.7}
        extra = set(rng.choice(np.arange(30, 40), size=rng.integers(0, 3)).tolist())
        preds.append(kept | extra)
        truths.append(truth)
    return preds, truths


@pytest.mark.parametrize("confidence", [0.95, 0.9])
@pytest.mark.parametrize(("seed", "w"), [(1, 40), (2, 120)])
def test_micro_f1_ci_against_scipy(seed: int, w: int, confidence: float) -> None:
    preds, truths = random_windows(seed, w)
    c = WindowCounts.from_sets(preds, truths)
    ref = bootstrap((c.tp, c.fp, c.fn), micro_f1_oracle, paired=True, vectorized=True,
                    method="percentile", n_resamples=B, confidence_level=confidence,
                    rng=np.random.default_rng(seed + 1000))
    est = f1_with_ci(preds, truths, n_resamples=B, confidence=confidence, seed=seed)
    assert est.value == pytest.approx(f1_score(preds, truths))
    assert est.lo == pytest.approx(ref.confidence_interval.low, abs=MC_TOL)
    assert est.hi == pytest.approx(ref.confidence_interval.high, abs=MC_TOL)


@pytest.mark.parametrize("seed", [3, 4])
def test_macro_f1_and_subset_accuracy_ci_against_scipy(seed: int) -> None:
    preds, truths = random_windows(seed, 80)
    f1_w = np.array([2 * len(p & t) / (len(p) + len(t)) if p or t else 1.0
                     for p, t in zip(preds, truths, strict=True)])
    exact_w = np.array([float(p == t) for p, t in zip(preds, truths, strict=True)])
    for values, est in [
        (f1_w, f1_with_ci(preds, truths, "macro", n_resamples=B, seed=seed)),
        (exact_w, subset_accuracy_with_ci(preds, truths, n_resamples=B, seed=seed)),
    ]:
        ref = bootstrap((values,), np.mean, method="percentile", n_resamples=B,
                        rng=np.random.default_rng(seed + 1000))
        assert est.value == pytest.approx(values.mean())
        assert est.lo == pytest.approx(ref.confidence_interval.low, abs=MC_TOL)
        assert est.hi == pytest.approx(ref.confidence_interval.high, abs=MC_TOL)
    assert subset_accuracy_with_ci(preds, truths).value == subset_accuracy(preds, truths)


# --- hand-worked ---------------------------------------------------------------

def test_single_window_has_a_point_interval() -> None:
    est = f1_with_ci([{1, 2}], [{2, 3}])
    assert (est.value, est.lo, est.hi) == (0.5, 0.5, 0.5)


def test_constant_data_has_a_point_interval() -> None:
    est = bootstrap_ci(np.full(25, 0.5))
    assert est.ci == (0.5, 0.5) and est.value == 0.5


def test_two_windows_span_both_values() -> None:
    # Resample means of [0, 1] are 0, 1/2, 1 with probability 1/4, 1/2, 1/4; both tails
    # hold far more than 2.5 % of the draws, so the interval is exactly [0, 1].
    est = bootstrap_ci([0.0, 1.0], n_resamples=2000, seed=5)
    assert (est.value, est.lo, est.hi) == (0.5, 0.0, 1.0)
    # and at 40 % confidence (percentiles 30 and 70) it is the middle value only
    assert bootstrap_ci([0.0, 1.0], confidence=0.4, seed=5).ci == (0.5, 0.5)


def test_all_empty_windows_are_perfect() -> None:
    est = f1_with_ci([set(), set()], [set(), set()])
    assert est.ci == (1.0, 1.0) and est.value == 1.0
    assert subset_accuracy_with_ci([set()], [set()]).ci == (1.0, 1.0)


def test_deterministic_for_a_seed() -> None:
    preds, truths = random_windows(9, 50)
    a = f1_with_ci(preds, truths, seed=11)
    assert f1_with_ci(preds, truths, seed=11) == a
    assert f1_with_ci(preds, truths, seed=12) != a


def test_paired_columns_are_resampled_together() -> None:
    # x - y is 0 in every window, so a paired resample of (x, y) always gives 0;
    # unpaired resampling would not.
    x = np.arange(30, dtype=np.float64)
    est = bootstrap_ci((x, x.copy()), lambda a, b: (a - b).mean(axis=-1))
    assert est.ci == (0.0, 0.0)


def test_wider_at_higher_confidence() -> None:
    preds, truths = random_windows(6, 60)
    narrow = f1_with_ci(preds, truths, confidence=0.5)
    wide = f1_with_ci(preds, truths, confidence=0.99)
    assert wide.lo <= narrow.lo <= narrow.hi <= wide.hi


# --- properties ------------------------------------------------------------------

id_sets = st.sets(st.integers(0, 6), max_size=4)
window_pairs = st.lists(st.tuples(id_sets, id_sets), min_size=1, max_size=30)


@settings(max_examples=60, deadline=None)
@given(window_pairs, st.integers(0, 2**32 - 1))
def test_ci_bounds(ws: list[tuple[set[int], set[int]]], seed: int) -> None:
    preds, truths = [p for p, _ in ws], [t for _, t in ws]
    for avg in ("micro", "macro"):
        f = f1_with_ci(preds, truths, avg, n_resamples=500, seed=seed)
        assert 0.0 <= f.lo <= f.hi <= 1.0
        assert 0.0 <= f.value <= 1.0
    # Subset accuracy is a mean of 0/1 values: k* ~ Binomial(W, k/W), whose median is
    # exactly k because W * k/W is an integer, so >= half of the draws lie on each side
    # of the value and it falls inside any central interval (failure odds ~ 1e-100).
    s = subset_accuracy_with_ci(preds, truths, n_resamples=500, seed=seed)
    assert 0.0 <= s.lo <= s.value <= s.hi <= 1.0


# --- bad input -------------------------------------------------------------------

@pytest.mark.parametrize(("args", "kwargs", "field"), [
    (([],), {}, "data"),
    (([[1.0, 2.0], [3.0, 4.0, 5.0]],), {}, "data[1]"),
    (([1.0, float("nan")],), {}, "data"),
    ((np.ones((3, 3)),), {}, "data"),
    (([1.0, 2.0],), {"n_resamples": 0}, "n_resamples"),
    (([1.0, 2.0],), {"n_resamples": 10.5}, "n_resamples"),
    (([1.0, 2.0],), {"confidence": 1.0}, "confidence"),
    (([1.0, 2.0],), {"confidence": -0.1}, "confidence"),
    (([1.0, 2.0], lambda a: a), {}, "statistic"),      # does not reduce the window axis
])
def test_bootstrap_bad_input(args: tuple[Any, ...], kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        bootstrap_ci(*args, **kwargs)
    assert info.value.field == field


def test_with_ci_bad_input() -> None:
    with pytest.raises(InvalidInput) as info:
        f1_with_ci([{1}], [{1}], "samples")  # type: ignore[arg-type]
    assert info.value.field == "average"
    with pytest.raises(InvalidInput) as info:
        subset_accuracy_with_ci([{1}], [])
    assert info.value.field == "truths"
