"""Evaluation metrics of the paper: per-window set F1, subset accuracy, count MAE,
speed RMSE, agreement (Cohen's kappa) and confidence intervals.

A *window* is one stretch of a recording over which the robot describes its
scene. For each window there is a predicted and a ground-truth set of OSM ids
(any hashable: ``int`` ids, ``"way/123"`` strings, ``(type, id)`` tuples).

Empty-set conventions (used throughout):

* both sets empty -> precision = recall = F1 = 1 and the window counts as an
  exact match for subset accuracy (nothing to find, nothing claimed);
* a 0/0 ratio with only one set empty -> 0 (e.g. nothing predicted but
  something to find: precision 0, recall 0, F1 0), as sklearn's
  ``zero_division=0``.

F1 over windows is reported two ways; the paper does not say which one its
"F1" is, so both are provided and ``micro`` is the default:

* ``micro``: sum TP, FP, FN over windows, then F1 = 2TP / (2TP + FP + FN);
  large windows weigh more (sklearn ``average="micro"`` on binarized labels).
* ``macro``: mean of the per-window F1 (sklearn ``average="samples"``).

Confidence intervals are percentile bootstraps over windows (windows are the
independent unit, ids inside a window are not).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Literal

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Average = Literal["micro", "macro"]
AVERAGES: tuple[Average, ...] = ("micro", "macro")


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its confidence interval ``[lo, hi]``."""

    value: float
    lo: float
    hi: float

    @property
    def ci(self) -> tuple[float, float]:
        """The interval as ``(lo, hi)``."""
        return (self.lo, self.hi)


@dataclass(frozen=True)
class WindowCounts:
    """Per-window true positives, false positives and false negatives.

    Three parallel int64 arrays of shape (W,), one entry per window.
    """

    tp: IntArray
    fp: IntArray
    fn: IntArray

    def __post_init__(self) -> None:
        for name in ("tp", "fp", "fn"):
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.ndim != 1:
                raise InvalidInput(name, f"expected a 1-D array, got shape {np.shape(arr)}")
            if arr.shape != self.tp.shape:
                raise InvalidInput(name, f"expected shape {self.tp.shape} like tp, "
                                         f"got {arr.shape}")
            if arr.size and int(arr.min()) < 0:
                raise InvalidInput(name, "counts must be non-negative")
        if self.tp.size == 0:
            raise InvalidInput("windows", "need at least one window")

    @classmethod
    def from_sets(cls, preds: Sequence[Iterable[Hashable]],
                  truths: Sequence[Iterable[Hashable]]) -> WindowCounts:
        """Count TP/FP/FN per window from predicted and ground-truth id sets.

        Args:
            preds: one collection of predicted OSM ids per window.
            truths: one collection of ground-truth OSM ids per window, same length.

        Raises:
            InvalidInput: on mismatched lengths, no windows, a string given as a
                window (it would be split into characters) or a NaN id.
        """
        if len(preds) != len(truths):
            raise InvalidInput("truths", f"expected {len(preds)} windows like preds, "
                                         f"got {len(truths)}")
        tp = np.empty(len(preds), dtype=np.int64)
        fp = np.empty_like(tp)
        fn = np.empty_like(tp)
        for i, (p, t) in enumerate(zip(preds, truths, strict=True)):
            ps, ts = _as_id_set(p, f"preds[{i}]"), _as_id_set(t, f"truths[{i}]")
            inter = len(ps & ts)
            tp[i], fp[i], fn[i] = inter, len(ps) - inter, len(ts) - inter
        return cls(tp, fp, fn)

    @property
    def n_windows(self) -> int:
        """Number of windows W."""
        return int(self.tp.size)

    @property
    def exact(self) -> npt.NDArray[np.bool_]:
        """(W,) bool: the predicted set equals the true set (no FP and no FN)."""
        out: npt.NDArray[np.bool_] = (self.fp == 0) & (self.fn == 0)
        return out


def _as_id_set(ids: Iterable[Hashable], name: str) -> frozenset[Hashable]:
    if isinstance(ids, str | bytes):
        raise InvalidInput(name, "expected a collection of OSM ids, got a string")
    try:
        out = frozenset(ids)
    except TypeError as exc:
        raise InvalidInput(name, f"expected a collection of hashable OSM ids ({exc})") from exc
    if any(isinstance(x, float) and math.isnan(x) for x in out):
        raise InvalidInput(name, "OSM ids must not be NaN")
    return out


def _f1_from_counts(tp: npt.ArrayLike, fp: npt.ArrayLike, fn: npt.ArrayLike) -> FloatArray:
    """Vectorized F1 = 2TP / (2TP + FP + FN); 1 where the denominator is 0."""
    tp_, fp_, fn_ = (np.asarray(a, dtype=np.float64) for a in (tp, fp, fn))
    denom = 2.0 * tp_ + fp_ + fn_
    safe = np.where(denom > 0, denom, 1.0)
    return np.where(denom > 0, 2.0 * tp_ / safe, 1.0)


def set_prf(pred: Iterable[Hashable], truth: Iterable[Hashable]) -> tuple[float, float, float]:
    """Precision, recall and F1 of one window's predicted vs true id set.

    Both sets empty gives ``(1.0, 1.0, 1.0)``; any other 0/0 ratio is 0 (see
    the module docstring).
    """
    c = WindowCounts.from_sets([pred], [truth])
    tp, fp, fn = int(c.tp[0]), int(c.fp[0]), int(c.fn[0])
    if tp + fp + fn == 0:
        return (1.0, 1.0, 1.0)
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    return (precision, recall, float(_f1_from_counts(tp, fp, fn)))


def per_window_f1(counts: WindowCounts) -> FloatArray:
    """(W,) F1 of each window."""
    return _f1_from_counts(counts.tp, counts.fp, counts.fn)


def micro_f1(counts: WindowCounts) -> float:
    """F1 of the TP/FP/FN summed over windows (1.0 if every window is empty)."""
    return float(_f1_from_counts(counts.tp.sum(), counts.fp.sum(), counts.fn.sum()))


def macro_f1(counts: WindowCounts) -> float:
    """Mean over windows of the per-window F1."""
    return float(per_window_f1(counts).mean())


def _check_average(average: str) -> Average:
    if average not in AVERAGES:
        raise InvalidInput("average", f"unknown average {average!r}; valid: {', '.join(AVERAGES)}")
    return average  # type: ignore[return-value]


def f1_score(preds: Sequence[Iterable[Hashable]], truths: Sequence[Iterable[Hashable]],
             average: Average = "micro") -> float:
    """F1 over windows of predicted vs true id sets.

    Args:
        preds: one collection of predicted OSM ids per window.
        truths: one collection of ground-truth OSM ids per window.
        average: ``"micro"`` (pooled counts, default) or ``"macro"`` (mean of
            per-window F1); the paper does not say which it reports.
    """
    avg = _check_average(average)
    counts = WindowCounts.from_sets(preds, truths)
    return micro_f1(counts) if avg == "micro" else macro_f1(counts)


def subset_accuracy(preds: Sequence[Iterable[Hashable]],
                    truths: Sequence[Iterable[Hashable]]) -> float:
    """Fraction of windows whose predicted set equals the true set exactly."""
    return float(WindowCounts.from_sets(preds, truths).exact.mean())


# --- bootstrap ---------------------------------------------------------------

def _mean_last_axis(x: FloatArray) -> FloatArray:
    return np.asarray(x.mean(axis=-1), dtype=np.float64)


#: Most resampled window indices (B*W) one :func:`bootstrap_ci` draws: 8 bytes each,
#: times the statistic's inputs (5e7: 400 MB of indices; 2000 resamples of 25,000
#: windows). ``--resamples 1e13`` asked numpy for 291 TiB.
MAX_RESAMPLED = 50_000_000


def bootstrap_ci(data: npt.ArrayLike | Sequence[npt.ArrayLike],
                 statistic: Callable[..., FloatArray] = _mean_last_axis, *,
                 n_resamples: int = 2000, confidence: float = 0.95,
                 seed: int | None = 0) -> Estimate:
    """Percentile bootstrap over windows.

    Windows are resampled with replacement, all arrays with the same indices
    (paired), through one (n_resamples, W) index matrix.

    Args:
        data: one per-window array of shape (W,), or a sequence of parallel
            (W,) arrays (e.g. ``(tp, fp, fn)``).
        statistic: vectorized; called as ``statistic(*arrays)`` with each array
            of shape (B, W) and must return shape (B,). Default: the mean.
        n_resamples: B; more gives a steadier interval at linear cost in time
            and B*W memory.
        confidence: two-sided level in (0, 1).
        seed: seed of ``numpy.random.default_rng``; a fixed seed gives the same
            interval every time, ``None`` draws fresh entropy.

    Returns:
        ``statistic`` on the full data, with the ``(1 - confidence) / 2`` and
        ``(1 + confidence) / 2`` percentiles (linear interpolation) of the
        resampled statistics. The value need not lie inside the interval for
        every statistic.

    Raises:
        InvalidInput: on no windows, arrays of unequal length, non-finite
            values, n_resamples < 1 or B*W over :data:`MAX_RESAMPLED`, a negative
            seed or confidence outside (0, 1).
    """
    arrays = _as_columns(data)
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int | np.integer) \
            or n_resamples < 1:
        raise InvalidInput("n_resamples", f"must be an integer >= 1, got {n_resamples!r}")
    _check_confidence(confidence)
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
                             or seed < 0):
        raise InvalidInput("seed", f"must be an integer >= 0, got {seed!r}")
    w = arrays[0].shape[0]
    if n_resamples * w > MAX_RESAMPLED:
        raise InvalidInput("n_resamples", f"at most {max(MAX_RESAMPLED // w, 1)} for {w} "
                           f"windows (B*W <= {MAX_RESAMPLED:.0e} resampled indices), got "
                           f"{n_resamples}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, w, size=(int(n_resamples), w))
    value = np.asarray(statistic(*(a[np.newaxis, :] for a in arrays)), dtype=np.float64)
    stats = np.asarray(statistic(*(a[idx] for a in arrays)), dtype=np.float64)
    if value.shape != (1,) or stats.shape != (n_resamples,):
        raise InvalidInput("statistic", "must reduce the last axis: (B, W) arrays -> (B,), "
                                        f"got {stats.shape} for B={n_resamples}")
    alpha = 1.0 - confidence
    lo, hi = np.quantile(stats, [alpha / 2.0, 1.0 - alpha / 2.0])
    return Estimate(float(value[0]), float(lo), float(hi))


def _as_columns(data: npt.ArrayLike | Sequence[npt.ArrayLike]) -> list[FloatArray]:
    if isinstance(data, list | tuple) and data and all(np.ndim(d) == 1 for d in data):
        cols = [np.asarray(d, dtype=np.float64) for d in data]
    else:
        cols = [np.asarray(data, dtype=np.float64)]
    for i, c in enumerate(cols):
        name = f"data[{i}]" if len(cols) > 1 else "data"
        if c.ndim != 1:
            raise InvalidInput(name, f"expected a per-window array of shape (W,), got {c.shape}")
        if c.size == 0:
            raise InvalidInput(name, "need at least one window")
        if c.shape != cols[0].shape:
            raise InvalidInput(name, f"expected shape {cols[0].shape} like data[0], got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise InvalidInput(name, "must be finite (got NaN or inf)")
    return cols


def _check_confidence(confidence: float) -> None:
    if not (isinstance(confidence, float | int) and 0.0 < confidence < 1.0):
        raise InvalidInput("confidence", f"must lie in (0, 1), got {confidence!r}")


def _micro_f1_stat(tp: FloatArray, fp: FloatArray, fn: FloatArray) -> FloatArray:
    return _f1_from_counts(tp.sum(axis=-1), fp.sum(axis=-1), fn.sum(axis=-1))


def f1_with_ci(preds: Sequence[Iterable[Hashable]], truths: Sequence[Iterable[Hashable]],
               average: Average = "micro", *, n_resamples: int = 2000,
               confidence: float = 0.95, seed: int | None = 0) -> Estimate:
    """F1 over windows (see :func:`f1_score`) with a percentile-bootstrap CI.

    For ``micro`` the TP/FP/FN of each window are resampled together and
    pooled per resample; for ``macro`` the per-window F1 values are resampled.
    """
    avg = _check_average(average)
    counts = WindowCounts.from_sets(preds, truths)
    if avg == "micro":
        return bootstrap_ci((counts.tp, counts.fp, counts.fn), _micro_f1_stat,
                            n_resamples=n_resamples, confidence=confidence, seed=seed)
    return bootstrap_ci(per_window_f1(counts), n_resamples=n_resamples,
                        confidence=confidence, seed=seed)


def subset_accuracy_with_ci(preds: Sequence[Iterable[Hashable]],
                            truths: Sequence[Iterable[Hashable]], *,
                            n_resamples: int = 2000, confidence: float = 0.95,
                            seed: int | None = 0) -> Estimate:
    """Subset accuracy (exact set match per window) with a percentile-bootstrap CI."""
    exact = WindowCounts.from_sets(preds, truths).exact.astype(np.float64)
    return bootstrap_ci(exact, n_resamples=n_resamples, confidence=confidence, seed=seed)


# --- errors of counts and speeds ---------------------------------------------

def _paired(pred: npt.ArrayLike, truth: npt.ArrayLike,
            nonnegative: bool) -> tuple[FloatArray, FloatArray]:
    p = np.atleast_1d(np.asarray(pred, dtype=np.float64))
    t = np.atleast_1d(np.asarray(truth, dtype=np.float64))
    for name, arr in (("pred", p), ("truth", t)):
        if arr.ndim != 1:
            raise InvalidInput(name, f"expected shape (N,), got {arr.shape}")
        if arr.size == 0:
            raise InvalidInput(name, "need at least one value")
        if not np.all(np.isfinite(arr)):
            raise InvalidInput(name, "must be finite (got NaN or inf)")
        if nonnegative and np.any(arr < 0):
            raise InvalidInput(name, "counts must be non-negative")
    if p.shape != t.shape:
        raise InvalidInput("truth", f"expected shape {p.shape} like pred, got {t.shape}")
    return p, t


def count_mae(pred_counts: npt.ArrayLike, true_counts: npt.ArrayLike) -> float:
    """Mean absolute error of per-window object counts (N,), in objects."""
    p, t = _paired(pred_counts, true_counts, nonnegative=True)
    return float(np.mean(np.abs(p - t)))


def rmse(pred: npt.ArrayLike, truth: npt.ArrayLike) -> float:
    """Root mean squared error of (N,) values, in their unit (speeds: m/s)."""
    p, t = _paired(pred, truth, nonnegative=False)
    return float(np.sqrt(np.mean((p - t) ** 2)))


# --- proportions and agreement -----------------------------------------------

def _check_count(value: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InvalidInput(name, f"must be an integer, got {value!r}")
    if value < 0:
        raise InvalidInput(name, f"must be non-negative, got {value}")
    return int(value)


def wilson_ci(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n (e.g. LLM error prevalence).

    Stays inside [0, 1] and is usable at k = 0 and k = n, where the Wald
    interval collapses.

    Raises:
        InvalidInput: when k or n is not a non-negative integer, n == 0 or k > n.
    """
    k_, n_ = _check_count(k, "k"), _check_count(n, "n")
    if n_ == 0:
        raise InvalidInput("n", "a proportion needs at least one trial")
    if k_ > n_:
        raise InvalidInput("k", f"must not exceed n={n_}, got {k_}")
    _check_confidence(confidence)
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    z2 = z * z
    p = k_ / n_
    denom = 1.0 + z2 / n_
    center = (p + z2 / (2.0 * n_)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n_ + z2 / (4.0 * n_ * n_))
    return (max(0.0, center - half), min(1.0, center + half))


def cohens_kappa(a: Sequence[Hashable], b: Sequence[Hashable]) -> float:
    """Cohen's kappa (unweighted) of two raters' labels for the same N items.

    kappa = (p_o - p_e) / (1 - p_e). When p_e == 1 (both raters gave every
    item the same single label) kappa is 0/0; this returns 1.0 there, since
    the raters agree perfectly (sklearn returns NaN unless
    ``replace_undefined_by`` is set).

    Raises:
        InvalidInput: on mismatched lengths, no items or a NaN label.
    """
    if len(a) != len(b):
        raise InvalidInput("b", f"expected {len(a)} labels like a, got {len(b)}")
    if len(a) == 0:
        raise InvalidInput("a", "need at least one labelled item")
    codes: dict[Hashable, int] = {}
    ia = np.empty(len(a), dtype=np.int64)
    ib = np.empty_like(ia)
    for name, labels, out in (("a", a, ia), ("b", b, ib)):
        for i, lab in enumerate(labels):
            if isinstance(lab, float) and math.isnan(lab):
                raise InvalidInput(f"{name}[{i}]", "label must not be NaN")
            out[i] = codes.setdefault(lab, len(codes))
    n_lab, n = len(codes), len(a)
    confusion = np.bincount(ia * n_lab + ib, minlength=n_lab * n_lab).reshape(n_lab, n_lab)
    chance = int(confusion.sum(axis=1) @ confusion.sum(axis=0))  # n^2 * p_e, exact
    if chance == n * n:
        return 1.0
    p_o = np.trace(confusion) / n
    p_e = chance / (n * n)
    return float((p_o - p_e) / (1.0 - p_e))
