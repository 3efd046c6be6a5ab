"""Set metrics, errors, Wilson interval and kappa against hand-worked values and
independent oracles (sklearn, statsmodels)."""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Iterable, Sequence
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.exceptions import UndefinedMetricWarning
from sklearn.metrics import (
    accuracy_score,
    cohen_kappa_score,
    mean_absolute_error,
    precision_score,
    recall_score,
    root_mean_squared_error,
)
from sklearn.metrics import f1_score as sk_f1_score
from sklearn.preprocessing import MultiLabelBinarizer
from statsmodels.stats.proportion import proportion_confint

from pgg.errors import InvalidInput
from pgg.eval import (
    WindowCounts,
    cohens_kappa,
    count_mae,
    f1_score,
    macro_f1,
    micro_f1,
    per_window_f1,
    rmse,
    set_prf,
    subset_accuracy,
    wilson_ci,
)

Windows = list[set[Hashable]]


def binarize(preds: Sequence[Iterable[Hashable]],
             truths: Sequence[Iterable[Hashable]]) -> tuple[Any, Any]:
    """(W, L) indicator matrices over the union of all ids, for sklearn.

    Two ids that occur nowhere are added so that L >= 2 and sklearn sees a
    multilabel matrix; unused columns change no per-window or pooled count.
    """
    universe = sorted({str(x) for w in [*preds, *truths] for x in w} | {"~pad0", "~pad1"})
    mlb = MultiLabelBinarizer(classes=universe)
    return (mlb.fit_transform([[str(x) for x in w] for w in truths]),
            mlb.transform([[str(x) for x in w] for w in preds]))


# --- one window --------------------------------------------------------------

@pytest.mark.parametrize(("pred", "truth", "expected"), [
    ({1, 2, 3}, {2, 3, 4}, (2 / 3, 2 / 3, 2 / 3)),
    ({1}, {1, 2, 3, 4}, (1.0, 0.25, 0.4)),           # F1 = 2*1 / (2 + 0 + 3)
    ({1, 2, 3, 4}, {1}, (0.25, 1.0, 0.4)),
    ({5}, {6}, (0.0, 0.0, 0.0)),
    (set(), set(), (1.0, 1.0, 1.0)),                 # nothing to find, nothing claimed
    (set(), {1}, (0.0, 0.0, 0.0)),                   # 0/0 precision -> 0
    ({1}, set(), (0.0, 0.0, 0.0)),                   # 0/0 recall -> 0
    ({"way/1", "node/2"}, {"way/1"}, (0.5, 1.0, 2 / 3)),
    ([1, 1, 2], [2], (0.5, 1.0, 2 / 3)),             # duplicates collapse to a set
    ({("way", 7), ("node", 7)}, [("way", 7)], (0.5, 1.0, 2 / 3)),
])
def test_set_prf_hand_worked(pred: Iterable[Hashable], truth: Iterable[Hashable],
                             expected: tuple[float, float, float]) -> None:
    assert set_prf(pred, truth) == pytest.approx(expected, abs=1e-15)


# Hand-worked: window 0 exact (tp=3), window 1 wrong (fp=1, fn=1), window 2 empty.
#   micro = 2*3 / (2*3 + 1 + 1) = 0.75 in both cases (the empty window adds no counts);
#   macro = (1 + 0) / 2 = 0.5 without, (1 + 0 + 1) / 3 = 2/3 with the empty window.
@pytest.mark.parametrize(("preds", "truths", "micro", "macro", "subset"), [
    ([{1, 2, 3}, {4}], [{1, 2, 3}, {5}], 0.75, 0.5, 0.5),
    ([{1, 2, 3}, {4}, set()], [{1, 2, 3}, {5}, set()], 0.75, 2 / 3, 2 / 3),
    ([set(), set()], [set(), set()], 1.0, 1.0, 1.0),
    ([set()], [{1}], 0.0, 0.0, 0.0),
])
def test_window_averages_hand_worked(preds: Windows, truths: Windows, micro: float,
                                     macro: float, subset: float) -> None:
    assert f1_score(preds, truths) == pytest.approx(micro)
    assert f1_score(preds, truths, average="micro") == pytest.approx(micro)
    assert f1_score(preds, truths, average="macro") == pytest.approx(macro)
    assert subset_accuracy(preds, truths) == pytest.approx(subset)


def test_window_counts_hand_worked() -> None:
    c = WindowCounts.from_sets([{1, 2, 3}, {4}, set()], [{1, 2}, {4}, {9}])
    np.testing.assert_array_equal(c.tp, [2, 1, 0])
    np.testing.assert_array_equal(c.fp, [1, 0, 0])
    np.testing.assert_array_equal(c.fn, [0, 0, 1])
    np.testing.assert_array_equal(c.exact, [False, True, False])
    assert c.n_windows == 3
    np.testing.assert_allclose(per_window_f1(c), [0.8, 1.0, 0.0])
    assert micro_f1(c) == pytest.approx(6 / 8)
    assert macro_f1(c) == pytest.approx(0.6)


# --- sklearn oracle ------------------------------------------------------------

# Random windows over a small id universe, empty windows included.
id_sets = st.sets(st.integers(0, 9), max_size=6)
window_pairs = st.lists(st.tuples(id_sets, id_sets), min_size=1, max_size=25)


@settings(max_examples=150, deadline=None)
@given(window_pairs)
def test_against_sklearn_multilabel(ws: list[tuple[set[int], set[int]]]) -> None:
    preds, truths = [p for p, _ in ws], [t for _, t in ws]
    y_true, y_pred = binarize(preds, truths)
    # zero_division only decides 0/0 = both sets empty; 1.0 is the documented convention
    assert f1_score(preds, truths, "micro") == pytest.approx(
        sk_f1_score(y_true, y_pred, average="micro", zero_division=1.0), abs=1e-12)
    assert f1_score(preds, truths, "macro") == pytest.approx(
        sk_f1_score(y_true, y_pred, average="samples", zero_division=1.0), abs=1e-12)
    assert subset_accuracy(preds, truths) == pytest.approx(accuracy_score(y_true, y_pred))


@pytest.mark.parametrize(("pred", "truth"), [
    ({1, 2, 3}, {2, 3, 4}), ({1}, {1, 2, 3, 4}), (set(), {1, 2}), ({1, 2}, set()),
    ({7}, {8}), (set(), set()), ({"a", "b", "c"}, {"c"}),
])
def test_set_prf_against_sklearn(pred: set[Hashable], truth: set[Hashable]) -> None:
    row_t, row_p = binarize([pred], [truth])
    # per-window 0/0: 1 when both sets are empty, else 0 (module convention)
    zd = 1.0 if not pred and not truth else 0.0
    expected = (precision_score(row_t, row_p, average="samples", zero_division=zd),
                recall_score(row_t, row_p, average="samples", zero_division=zd),
                sk_f1_score(row_t, row_p, average="samples", zero_division=1.0))
    assert set_prf(pred, truth) == pytest.approx(expected, abs=1e-12)


@settings(max_examples=150, deadline=None)
@given(id_sets, id_sets)
def test_set_prf_properties(pred: set[int], truth: set[int]) -> None:
    p, r, f = set_prf(pred, truth)
    assert all(0.0 <= v <= 1.0 for v in (p, r, f))
    assert set_prf(truth, pred) == pytest.approx((r, p, f))
    assert (f == 1.0) == (pred == truth)
    if p > 0 and r > 0:
        assert f == pytest.approx(2 * p * r / (p + r))


@settings(max_examples=150, deadline=None)
@given(window_pairs)
def test_micro_is_a_weighted_mean_of_window_f1(ws: list[tuple[set[int], set[int]]]) -> None:
    c = WindowCounts.from_sets([p for p, _ in ws], [t for _, t in ws])
    nonempty = (2 * c.tp + c.fp + c.fn) > 0  # windows that carry micro-F1 weight
    f = per_window_f1(c)[nonempty]
    if f.size == 0:  # every window empty on both sides
        assert micro_f1(c) == 1.0
    else:
        assert f.min() - 1e-12 <= micro_f1(c) <= f.max() + 1e-12
    assert 0.0 <= macro_f1(c) <= 1.0


# --- counts and speeds ---------------------------------------------------------

@pytest.mark.parametrize(("pred", "truth", "mae"), [
    ([3, 0, 2], [1, 0, 5], 5 / 3),
    ([0], [0], 0.0),
    ([1.5, 2.0], [1.0, 3.0], 0.75),
    (4, 1, 3.0),
])
def test_count_mae_hand_worked(pred: Any, truth: Any, mae: float) -> None:
    assert count_mae(pred, truth) == pytest.approx(mae)


@pytest.mark.parametrize(("pred", "truth", "expected"), [
    ([1.0, 2.0], [1.0, 4.0], math.sqrt(2.0)),
    ([0.0, 0.0, 0.0, 0.0], [1.0, -1.0, 1.0, -1.0], 1.0),
    ([1.25], [1.25], 0.0),
])
def test_rmse_hand_worked(pred: list[float], truth: list[float], expected: float) -> None:
    assert rmse(pred, truth) == pytest.approx(expected)


def test_mae_rmse_against_sklearn() -> None:
    rng = np.random.default_rng(7)
    counts_t, counts_p = rng.integers(0, 20, 200), rng.integers(0, 20, 200)
    assert count_mae(counts_p, counts_t) == pytest.approx(mean_absolute_error(counts_t, counts_p))
    speed_t, speed_p = rng.uniform(0, 3, 200), rng.uniform(0, 3, 200)
    assert rmse(speed_p, speed_t) == pytest.approx(root_mean_squared_error(speed_t, speed_p))


# --- Wilson --------------------------------------------------------------------

@pytest.mark.parametrize(("k", "n", "confidence"), [
    (0, 10, 0.95), (10, 10, 0.95), (3, 10, 0.95), (1, 1, 0.90), (0, 1, 0.99),
    (57, 200, 0.95), (500, 1000, 0.80), (1, 3, 0.5), (np.int64(4), np.int64(9), 0.95),
])
def test_wilson_against_statsmodels(k: int, n: int, confidence: float) -> None:
    lo, hi = proportion_confint(int(k), int(n), alpha=1 - confidence, method="wilson")
    assert wilson_ci(k, n, confidence) == pytest.approx((lo, hi), abs=1e-12)


def test_wilson_edges() -> None:
    lo, hi = wilson_ci(0, 20)
    assert lo == 0.0 and 0.0 < hi < 1.0
    lo, hi = wilson_ci(20, 20)
    assert hi == 1.0 and 0.0 < lo < 1.0


# --- Cohen's kappa --------------------------------------------------------------

@pytest.mark.parametrize(("a", "b"), [
    ([0, 1, 1, 0, 1], [0, 1, 0, 0, 1]),
    (["yes", "no", "yes", "yes"], ["yes", "yes", "yes", "no"]),
    (["a", "a", "b"], ["c", "c", "d"]),                      # disjoint label sets
    ([0, 1, 2, 2, 1, 0, 2], [0, 2, 2, 2, 1, 1, 2]),
    ([1, 0], [0, 1]),                                        # total disagreement: -1
    ([0, 0, 0, 1], [0, 0, 0, 0]),                            # one rater constant: 0
])
def test_kappa_against_sklearn(a: list[Hashable], b: list[Hashable]) -> None:
    assert cohens_kappa(a, b) == pytest.approx(cohen_kappa_score(a, b), abs=1e-12)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 3)), min_size=1, max_size=40))
def test_kappa_against_sklearn_random(pairs: list[tuple[int, int]]) -> None:
    a, b = [x for x, _ in pairs], [y for _, y in pairs]
    labels = sorted({*a, *b})
    if len(labels) == 1:  # p_e == 1: sklearn warns and uses replace_undefined_by
        with pytest.warns(UndefinedMetricWarning):
            expected = cohen_kappa_score(a, b, labels=[*labels, -1], replace_undefined_by=1.0)
    else:
        expected = cohen_kappa_score(a, b, labels=labels)
    assert cohens_kappa(a, b) == pytest.approx(expected, abs=1e-12)


def test_kappa_degenerate_single_label_is_one() -> None:
    # Both raters say "building" for everything: 0/0, defined as 1.0 (perfect agreement).
    assert cohens_kappa(["building"] * 5, ["building"] * 5) == 1.0
    with pytest.warns(UndefinedMetricWarning):
        assert cohen_kappa_score(["b"] * 5, ["b"] * 5, labels=["b", "x"],
                                 replace_undefined_by=1.0) == 1.0


# --- bad input -------------------------------------------------------------------

nan = float("nan")


@pytest.mark.parametrize(("fn", "args", "field"), [
    (f1_score, ([{1}], [{1}, {2}]), "truths"),
    (f1_score, ([], []), "windows"),
    (f1_score, ([{1}], [{1}], "weighted"), "average"),
    (f1_score, (["way/1"], [{"way/1"}]), "preds[0]"),      # a string is not a set of ids
    (f1_score, ([{1}], [{nan}]), "truths[0]"),
    (f1_score, ([[[1]]], [{1}]), "preds[0]"),              # unhashable id
    (subset_accuracy, ([{1}, {2}], [{1}]), "truths"),
    (set_prf, ({1}, "abc"), "truths[0]"),
    (count_mae, ([1, 2], [1]), "truth"),
    (count_mae, ([1, -2], [1, 2]), "pred"),
    (count_mae, ([1, 2], [1, nan]), "truth"),
    (count_mae, ([], []), "pred"),
    (count_mae, ([[1, 2]], [[1, 2]]), "pred"),
    (rmse, ([1.0, nan], [1.0, 2.0]), "pred"),
    (rmse, ([1.0, float("inf")], [1.0, 2.0]), "pred"),
    (rmse, ([1.0, 2.0, 3.0], [1.0, 2.0]), "truth"),
    (wilson_ci, (0, 0), "n"),
    (wilson_ci, (5, 4), "k"),
    (wilson_ci, (-1, 4), "k"),
    (wilson_ci, (1, -4), "n"),
    (wilson_ci, (1.5, 4), "k"),
    (wilson_ci, (True, 4), "k"),
    (wilson_ci, (1, 4, 1.0), "confidence"),
    (wilson_ci, (1, 4, 0.0), "confidence"),
    (cohens_kappa, ([1, 2], [1]), "b"),
    (cohens_kappa, ([], []), "a"),
    (cohens_kappa, ([1.0, nan], [1.0, 1.0]), "a[1]"),
])
def test_bad_input(fn: Callable[..., Any], args: tuple[Any, ...], field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        fn(*args)
    assert info.value.field == field


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"tp": np.array([1]), "fp": np.array([1, 2]), "fn": np.array([0])}, "fp"),
    ({"tp": np.array([[1]]), "fp": np.array([[1]]), "fn": np.array([[0]])}, "tp"),
    ({"tp": np.array([1]), "fp": np.array([-1]), "fn": np.array([0])}, "fp"),
    ({"tp": np.array([], dtype=np.int64), "fp": np.array([], dtype=np.int64),
      "fn": np.array([], dtype=np.int64)}, "windows"),
])
def test_window_counts_checks_shapes(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        WindowCounts(**kwargs)
    assert info.value.field == field
