"""Fold a person track's settled history into sums, so its record stays bounded.

The speed a recording reports at the end (:func:`pgg.grounding.window.finalize`)
is the mean of the RTS-smoothed speeds of a track's inlier observations. A
smoothed speed depends on the observations around it, a few smoother time
constants (~0.3-0.5 s for a walker seen by stereo) either way, and hardly at
all on those farther away. So once a track holds more than
``history_max`` observations, its kept history is smoothed with the same robust
smoother as at the end (:func:`pgg.grounding.kalman.smooth_track`), the speeds
of the samples older than ``lag_s`` before the newest one are added to running
sums (:class:`Folded`) and the observations older than that, less an
``overlap_s`` of context, are dropped. The next smoothing then starts warm
where it counts, and the end's smoothing of what is left counts only the
samples after ``counted_until_t_s``. Each sample is counted once.

What changes against smoothing the whole track at once: a sample within
``lag_s`` of a fold's newest observation is not counted then but at a later
fold, so every counted sample had at least ``lag_s`` of future data and
``overlap_s`` of past data (the whole track's smoothing has all of both); and
outliers are decided per kept history, not per track. The measured effect on
simulated walkers is in ``tests/unit/grounding/test_fold.py``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.grounding.kalman import KalmanConfig, RobustScale, smooth_track

FloatArray = npt.NDArray[np.float64]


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
            (:class:`pgg.grounding.kalman.RobustScale`): each fold's residual
            quartile (m) times the observations it counted, and their total.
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

    @property
    def scale(self) -> RobustScale | None:
        """The robust scale for the next smoothing of this track (None: none yet)."""
        if not self.quartile_weight:
            return None
        return RobustScale(self.quartile_sum_m, self.quartile_weight)


def fold(t_s: Sequence[float], z_enu: Sequence[tuple[float, float]],
         r_enu: Sequence[FloatArray], folded: Folded | None, *, history_max: int,
         lag_s: float, overlap_s: float, config: KalmanConfig) -> tuple[Folded, int]:
    """Fold the settled part of a history of more than ``history_max`` observations.

    Smooths the history (robust inliers, as at the end), adds the speeds of the
    inlier samples with ``counted_until < t <= t_last - lag_s`` to the sums and
    drops the observations before ``t_last - lag_s - overlap_s``. At most
    ``history_max`` observations remain: where the history is denser than
    ``history_max / (lag_s + overlap_s)`` Hz, the overlap and then the lag shrink
    (the counting boundary moves to the last dropped observation).

    Args:
        t_s: (N,) strictly increasing times (s), N > ``history_max`` >= 1.
        z_enu: (N,) east/north positions (m).
        r_enu: (N,) (2, 2) position covariances (m^2).
        folded: what earlier folds of this track counted, or None.
        history_max: most observations left after the fold.
        lag_s: samples this close (s) to the newest observation are not counted yet.
        overlap_s: observations this long (s) before the counting boundary are kept
            as the next smoothing's context.
        config: the smoother's parameters.

    Returns:
        ``(folded, k)``: the new sums and the number of leading observations to
        drop (>= 1).
    """
    n = len(t_s)
    since = -math.inf if folded is None else folded.counted_until_t_s
    cut = t_s[-1] - lag_s
    k = bisect.bisect_left(t_s, cut - overlap_s)
    if n - k > history_max:
        k = n - history_max
        cut = max(cut, t_s[k - 1])
    cut = max(cut, since)
    t = np.asarray(t_s)
    smooth = smooth_track(t, np.asarray(z_enu), np.asarray(r_enu), config,
                          scale=None if folded is None else folded.scale)
    counted = (smooth.t_s > since) & (smooth.t_s <= cut)
    speeds, sigmas = smooth.speed_kmh[counted], smooth.speed_sigma_kmh[counted]
    n_new = int(np.count_nonzero((t > since) & (t <= cut)))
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
    out = Folded(base[0] + float(speeds.sum()), base[1] + float(sigmas.sum()),
                 base[2] + len(speeds), base[3] + k, float(cut), *first, q_sum, q_weight)
    return out, k


def history_sums(t_s: Sequence[float], z_enu: Sequence[tuple[float, float]],
                 r_enu: Sequence[FloatArray], since_t_s: Sequence[float],
                 config: KalmanConfig, scale: RobustScale | None = None,
                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Times (s), smoothed speeds and 1-sigmas (km/h) of a kept history's uncounted
    samples.

    The history is smoothed as a whole (robust inliers); of its inlier samples,
    those after their observation's ``since_t_s`` (the track's
    ``counted_until_t_s``, -inf where nothing is folded) are returned, in time
    order. ``scale``: the folded part's robust scale (:attr:`Folded.scale`), as the
    folds used it. Needs at least two observations.
    """
    smooth = smooth_track(np.asarray(t_s), np.asarray(z_enu), np.asarray(r_enu), config,
                          scale=scale)
    new = smooth.t_s > np.asarray(since_t_s, dtype=np.float64)[smooth.inliers]
    return smooth.t_s[new], smooth.speed_kmh[new], smooth.speed_sigma_kmh[new]
