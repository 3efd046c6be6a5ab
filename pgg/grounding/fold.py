"""Fold a person track's settled history into sums, so its record stays bounded.

The speed a recording reports at the end (:func:`pgg.grounding.facts.finalize`)
is the mean of the RTS-smoothed speeds of a track's inlier observations. Once a
track holds more than ``history_max`` observations, its kept history is smoothed
with the same robust smoother as at the end (:func:`pgg.grounding.robust.smooth_track`),
the speeds of the samples older than ``lag_s`` before the newest one are added
to running sums (:class:`Folded`) and every observation up to that counting
boundary is dropped. What the next smoothing needs of the dropped part is kept
instead as a prior: the forward filter's state after the last counted inlier
(:attr:`Folded.prior`). For this linear-Gaussian model, a smoother started from
that filtered state gives the same estimates for the later observations as
smoothing the whole track (the forward states are the same, to the bit), so the
end's smoothing of what is left, which counts only the samples after
``counted_until_t_s``, starts where the folds stopped. Each sample is counted once.

What changes against smoothing the whole track at once: a sample within
``lag_s`` of a fold's newest observation is not counted then but at a later
fold, so every counted sample had at least ``lag_s`` of future data (the whole
track's smoothing has all of it); and outliers are decided per kept history, not
per track. With every observation an inlier and a lag of many smoother time
constants, the folded speed is the whole track's to rounding; the measured
effect of the lag on simulated walkers is in ``tests/unit/grounding/test_fold.py``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from pgg.grounding.kalman import KalmanConfig
from pgg.grounding.robust import RobustScale, SpeedTrack, smooth_track
from pgg.grounding.smoother import Prior

FloatArray = npt.NDArray[np.float64]

#: Row-major upper triangle of a 4x4 (the order of :attr:`Folded.prior_p`).
_TRIU = np.triu_indices(4)
#: Index of each (i, j) of a symmetric 4x4 in its row-major upper triangle.
_SYM = np.array([[0, 1, 2, 3], [1, 4, 5, 6], [2, 5, 7, 8], [3, 6, 8, 9]])


@dataclass(frozen=True)
class Folded:
    """The folded (dropped) part of a person track's history.

    Attributes:
        speed_sum_kmh: sum of the counted smoothed speeds (km/h).
        sigma_sum_kmh: sum of their 1-sigmas (km/h).
        n_samples: smoothed (inlier) samples counted.
        n_obs: raw observations dropped from the history, >= 1.
        counted_until_t_s: samples up to this time (s) are in the sums; later
            ones are not.
        first_t_s: time (s) of the track's first observation.
        first_z_enu: its east/north position (m).
        first_r_enu: its 2x2 covariance (m^2), row-major.
        quartile_sum_m, quartile_weight: the folded part's robust residual scale
            (:class:`pgg.grounding.robust.RobustScale`): each fold's residual
            quartile (m; the smallest of its passes',
            :attr:`pgg.grounding.robust.SpeedTrack.residual_quartile_m`) times
            the observations it counted, and their total.
        prior_t_s, prior_x, prior_p: the forward filter's state after the last
            counted sample: its time (s), state ``[e_m, ve_mps, n_m, vn_mps]`` and
            covariance's row-major upper triangle (10); all zeros while
            ``n_samples`` is 0 (no prior: the next smoothing starts cold).
    """

    speed_sum_kmh: float
    sigma_sum_kmh: float
    n_samples: int
    n_obs: int
    counted_until_t_s: float
    first_t_s: float
    first_z_enu: tuple[float, float]
    first_r_enu: tuple[float, float, float, float]
    quartile_sum_m: float = 0.0
    quartile_weight: int = 0
    prior_t_s: float = 0.0
    prior_x: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    prior_p: tuple[float, ...] = (0.0,) * 10

    @property
    def scale(self) -> RobustScale | None:
        """The robust scale for the next smoothing of this track (None: none yet)."""
        return pooled_scale([self])

    @property
    def prior(self) -> Prior | None:
        """The next smoothing's start (None: nothing counted, start cold)."""
        if not self.n_samples:
            return None
        return Prior(self.prior_t_s, np.array(self.prior_x),
                     np.array(self.prior_p, dtype=np.float64)[_SYM])

    def with_prior(self, prior: Prior | None) -> Folded:
        """This fold with ``prior`` as the next smoothing's start (None: none, all zeros)."""
        t_s, x, p = _prior_fields(prior)
        return replace(self, prior_t_s=t_s, prior_x=x, prior_p=p)


def pooled_scale(folds: Sequence[Folded]) -> RobustScale | None:
    """The robust scale of folded parts together (one track's, or those of the
    tracks a finalize smooths as one history); None while none has a weight."""
    weight = sum(f.quartile_weight for f in folds)
    if not weight:
        return None
    return RobustScale(sum(f.quartile_sum_m for f in folds), weight)


def _prior_fields(prior: Prior | None) -> tuple[float, tuple[float, float, float, float],
                                                 tuple[float, ...]]:
    """:class:`Folded`'s ``prior_t_s``, ``prior_x`` and ``prior_p`` of ``prior``."""
    if prior is None:
        return 0.0, (0.0, 0.0, 0.0, 0.0), (0.0,) * 10
    x = np.asarray(prior.x, dtype=np.float64).tolist()
    return (float(prior.t_s), (x[0], x[1], x[2], x[3]),
            tuple(np.asarray(prior.P, dtype=np.float64)[_TRIU].tolist()))


def fold(t_s: Sequence[float], z_enu: Sequence[tuple[float, float]],
         r_enu: Sequence[FloatArray], folded: Folded | None, *, history_max: int,
         lag_s: float, config: KalmanConfig) -> tuple[Folded, int, SpeedTrack]:
    """Fold the settled part of a history of more than ``history_max`` observations.

    Smooths the history (robust inliers, as at the end, from the earlier folds'
    prior), adds the speeds of the inlier samples with
    ``counted_until < t <= t_last - lag_s`` to the sums, keeps the filtered state
    after the last of them as the next prior and drops every observation up to
    ``t_last - lag_s``. A history that is no one object's
    (:func:`pgg.grounding.robust.coherent`) adds nothing (its residual quartile
    neither) and keeps the old prior; its observations are dropped all the same.
    At most ``history_max`` observations remain: where the history is denser than
    ``history_max / lag_s`` Hz, the lag shrinks (the counting boundary moves to the
    last dropped observation).

    Args:
        t_s: (N,) strictly increasing times (s), N > ``history_max`` >= 1, all after
            ``folded.counted_until_t_s``.
        z_enu: (N,) east/north positions (m).
        r_enu: (N,) (2, 2) position covariances (m^2).
        folded: what earlier folds of this track counted, or None.
        history_max: most observations left after the fold.
        lag_s: samples this close (s) to the newest observation are not counted yet.
        config: the smoother's parameters.

    Returns:
        ``(folded, k, smooth)``: the new sums, the number of leading observations
        to drop (>= 1) and the smoothing of the whole history it made.
    """
    n = len(t_s)
    since = -math.inf if folded is None else folded.counted_until_t_s
    cut = t_s[-1] - lag_s
    k = bisect.bisect_right(t_s, cut)
    if n - k > history_max:
        k = n - history_max
        cut = t_s[k - 1]
    cut = max(cut, since)
    t = np.asarray(t_s)
    smooth = smooth_track(t, np.asarray(z_enu), np.asarray(r_enu), config,
                          scale=None if folded is None else folded.scale,
                          prior=None if folded is None else folded.prior)
    lo, hi = np.searchsorted(smooth.t_s, [since, cut], side="right").tolist()
    one_object = smooth.one_object
    if not one_object:
        hi = lo  # no one's speeds: dropped uncounted, as finalize would leave them out
    speeds, sigmas = smooth.speed_kmh[lo:hi], smooth.speed_sigma_kmh[lo:hi]
    n_new = int(np.count_nonzero((t > since) & (t <= cut))) if one_object else 0
    if folded is None:
        r0 = np.asarray(r_enu[0], dtype=np.float64).reshape(4).tolist()
        first = (float(t_s[0]), (float(z_enu[0][0]), float(z_enu[0][1])),
                 (r0[0], r0[1], r0[2], r0[3]))
        base = (0.0, 0.0, 0, 0, 0.0, 0)
    else:
        first = (folded.first_t_s, folded.first_z_enu, folded.first_r_enu)
        base = (folded.speed_sum_kmh, folded.sigma_sum_kmh, folded.n_samples, folded.n_obs,
                folded.quartile_sum_m, folded.quartile_weight)
    q_sum, q_weight = base[4], base[5]
    if math.isfinite(smooth.residual_quartile_m) and n_new:
        q_sum += smooth.residual_quartile_m * n_new
        q_weight += n_new
    # the filtered state after the last counted sample; none counted: the old one
    prior = smooth.prior_at(hi - 1) if hi > lo else (None if folded is None else folded.prior)
    out = Folded(base[0] + float(speeds.sum()), base[1] + float(sigmas.sum()),
                 base[2] + (hi - lo), base[3] + k, float(cut), *first, q_sum, q_weight,
                 *_prior_fields(prior))
    return out, k, smooth


class HistorySpeeds(NamedTuple):
    """:func:`history_sums`' answer: the uncounted inlier samples of a kept history.

    Attributes:
        t_s: (M,) their times (s), in time order.
        speed_kmh, sigma_kmh: (M,) their smoothed speeds and 1-sigmas (km/h).
        one_object: whether the history's scatter fits its observations' noise
            (:func:`pgg.grounding.robust.coherent`); False: no speed to report.
    """

    t_s: FloatArray
    speed_kmh: FloatArray
    sigma_kmh: FloatArray
    one_object: bool


def history_sums(t_s: Sequence[float], z_enu: Sequence[tuple[float, float]],
                 r_enu: Sequence[FloatArray], since_t_s: Sequence[float],
                 config: KalmanConfig, scale: RobustScale | None = None,
                 prior: Prior | None = None) -> HistorySpeeds:
    """Times (s), smoothed speeds and 1-sigmas (km/h) of a kept history's uncounted
    samples, and whether the history is one object's.

    The history is smoothed as a whole (robust inliers); of its inlier samples,
    those after their observation's ``since_t_s`` (the track's
    ``counted_until_t_s``, -inf where nothing is folded) are returned, in time
    order. ``scale`` and ``prior``: the folded part's robust scale and filtered
    state (:attr:`Folded.scale`, :attr:`Folded.prior`), as the folds used them.
    Needs at least two observations, or one and a prior.
    """
    smooth = smooth_track(np.asarray(t_s), np.asarray(z_enu), np.asarray(r_enu), config,
                          scale=scale, prior=prior)
    new = smooth.t_s > np.asarray(since_t_s, dtype=np.float64)[smooth.inliers]
    return HistorySpeeds(smooth.t_s[new], smooth.speed_kmh[new], smooth.speed_sigma_kmh[new],
                         smooth.one_object)
