"""Robust RTS smoothing of a whole person track: speeds for finalize and folds.

:func:`smooth_track` filters and RTS-smooths a track (the model of
:mod:`pgg.grounding.kalman`, with :mod:`pgg.grounding.smoother`'s fast smoother,
equal to filterpy's ``rts_smoother`` to rounding) when a recording is finalized,
and a person's kept history when it is folded (:mod:`pgg.grounding.fold`), then
seeded with the filtered state the fold kept (a :class:`Prior`).

Smoothing is robust (:func:`robust_inliers`): stereo depth now and then bleeds
onto a nearer occluder and moves a point metres along its ray, often for a
third of the samples and sometimes for the first ones of a track, where an
online gate has no reference yet. The smoother therefore re-decides, from the
whole track, which observations belong to the person: those near the densest
quarter of the positions around each time (:func:`running_modes`; a running
median where a track is sparse), then near the smoothed trajectory itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.grounding import smoother
from pgg.grounding.kalman import KalmanConfig, check_track, measurement_noise, speed_kmh
from pgg.grounding.smoother import Prior

FloatArray = npt.NDArray[np.float64]


#: Largest robust residual scale of one object's track, in its observations' own
#: 1-sigmas (:func:`coherent`).
MAX_RESIDUAL_SIGMAS = 2.0


def coherent(residual_quartile_m: float, r_enu: npt.ArrayLike) -> bool:
    """Whether a smoothed track's scatter fits its observations' noise: one object.

    ``residual_quartile_m`` is the lower quartile of the observations' distances
    from their robust references (:attr:`SpeedTrack.residual_quartile_m`); for
    measurement noise alone it is ~0.76 sigma (Rayleigh), less where the pose
    error, common to the whole track, is part of the covariances ``r_enu``. Above
    ``MAX_RESIDUAL_SIGMAS`` sigma (the median over the track of
    ``sqrt(trace(R) / 2)``), three quarters of the observations lie beyond
    2 sigma, each with probability e^-2 ~ 0.14 for one object under the model:
    under 0.2 % for 5 observations, less for more. Such a track is no person
    moving under the model: a false detection whose depth is drawn anew every
    frame, or depths that never settled on one surface; the robust smoother
    learns its scale from the track and keeps every observation, and the speed
    it gives is noise (a two-frame jump along the ray reads as 100 km/h).
    True where no scale was decided (NaN: under 5 observations).

    Args:
        residual_quartile_m: the track's robust residual quartile (m), or NaN.
        r_enu: (N, 2, 2) the observations' position covariances (m^2), N >= 1.
    """
    if not math.isfinite(residual_quartile_m):
        return True
    var = np.trace(np.asarray(r_enu, dtype=np.float64), axis1=1, axis2=2) / 2.0
    return residual_quartile_m <= MAX_RESIDUAL_SIGMAS * math.sqrt(float(np.median(var)))


@dataclass(frozen=True)
class SpeedTrack:
    """Smoothed kinematics of one track.

    Attributes:
        t_s: (T,) times (s).
        x: (T, 4) smoothed states; P: (T, 4, 4) their covariances.
        speed_kmh: (T,) smoothed speed; speed_sigma_kmh: (T,) its 1-sigma.
        inliers: bool (N,) over the N observations given to :func:`smooth_track`:
            which of them are the T smoothed ones (the rest were outliers).
        residual_quartile_m: lower quartile (m) of the N observations' distances
            from their robust references, before pooling with a
            :class:`RobustScale`: the smallest of the smoothing passes' and the
            left-out running median's (:func:`_inliers`; NaN where no outliers
            were decided).
        x_filtered, P_filtered: (T, 4) and (T, 4, 4) the forward filter's states
            and covariances (a fold keeps one as the next smoothing's
            :class:`Prior`); None where not given.
        one_object: whether the observations' scatter fits their noise
            (:func:`coherent` of ``residual_quartile_m`` and their covariances);
            False: the speeds are no one's and are not reported.
    """

    t_s: FloatArray
    x: FloatArray
    P: FloatArray
    speed_kmh: FloatArray
    speed_sigma_kmh: FloatArray
    inliers: npt.NDArray[np.bool_]
    residual_quartile_m: float = math.nan
    x_filtered: FloatArray | None = None
    P_filtered: FloatArray | None = None
    one_object: bool = True

    def prior_at(self, i: int) -> Prior:
        """The filtered state after smoothed sample ``i``, as a :class:`Prior`."""
        if self.x_filtered is None or self.P_filtered is None:
            raise ValueError("this SpeedTrack holds no filtered states")
        return Prior(float(self.t_s[i]), self.x_filtered[i].copy(), self.P_filtered[i].copy())

    @property
    def mean_speed_kmh(self) -> float:
        """Mean smoothed speed over the track (km/h)."""
        return float(self.speed_kmh.mean())


def _forward(t: FloatArray, z: FloatArray, R: FloatArray, config: KalmanConfig,
             prior: Prior | None = None) -> smoother.FilterPass:
    """The forward pass of :func:`filter_track` on a checked track (its states to the
    bit for symmetric ``R``), kept for the fast RTS smoother of :mod:`.smoother`;
    from ``prior`` where given."""
    return smoother.forward(t, z, R, config.accel_sigma_mps2 ** 2,
                            config.init_speed_sigma_mps ** 2, prior)


#: Fewest samples in a running-median window (a median of one or two is no reference).
_MIN_WINDOW = 5
#: Lower quartile of the residual distances: the robust sigma's quantile.
_SIGMA_QUANTILE = 0.25


def lower_quartile(d: FloatArray) -> float:
    """``np.quantile(d, 0.25)`` of finite ``d`` (N,), N >= 1, to the bit, by a
    partition (numpy's 'linear' method and its interpolation, at ~1/15 of its
    cost: each robust smoothing takes three or four)."""
    n = len(d)
    h = (n - 1) * _SIGMA_QUANTILE
    i = math.floor(h)
    if i + 1 >= n:
        return float(np.max(d))
    part = np.partition(d, (i, i + 1))
    a, b = float(part[i]), float(part[i + 1])
    gamma = h - i
    diff = b - a
    return b - diff * (1.0 - gamma) if gamma >= 0.5 else a + diff * gamma


def running_median(t_s: FloatArray, z: FloatArray, half_s: float) -> FloatArray:
    """Component-wise median (T, 2) of the positions within ``+-half_s`` of each time.

    A window with fewer than 5 samples (sparse or short tracks) takes the
    5 nearest by index instead.
    """
    return running_medians(t_s, z, half_s)[0]


def running_medians(t_s: FloatArray, z: FloatArray, half_s: float,
                    ) -> tuple[FloatArray, FloatArray]:
    """:func:`running_median` (T, 2), and the same medians with each position left
    out of its own window (T, 2; NaN for T < 2), from one sort.

    A window's median is pulled toward each of its points, most where the window
    is small (5 samples: the point is often its own median); without the point,
    its distance from the median holds the neighbours' spread.
    """
    n = len(t_s)
    k = np.arange(n)
    lo = np.minimum(np.searchsorted(t_s, t_s - half_s, "left"),
                    np.clip(k - _MIN_WINDOW // 2, 0, max(n - _MIN_WINDOW, 0)))
    hi = np.maximum(np.searchsorted(t_s, t_s + half_s, "right"),
                    np.minimum(lo + _MIN_WINDOW, n))
    count = hi - lo
    width = int(count.max())
    idx = lo[:, None] + np.arange(width)[None, :]  # (T, W), padded past hi with NaN
    inside = idx < hi[:, None]
    windows = np.sort(np.where(inside[:, :, None], z[np.minimum(idx, n - 1)], np.nan), axis=1)
    # NaN sorts last: the middle one (or two) of each window's ``count`` values, as
    # ``np.nanmedian(windows, axis=1)`` takes them (the same bits, ~7x faster)
    lower = np.take_along_axis(windows, ((count - 1) // 2)[:, None, None], axis=1)[:, 0]
    upper = np.take_along_axis(windows, (count // 2)[:, None, None], axis=1)[:, 0]
    out: FloatArray = (lower + upper) / 2.0
    if n < 2:
        return out, np.full_like(out, np.nan)
    # without the point: its rank r in each axis's sorted window (one of equal
    # values, which removes the same multiset); the others' middle positions p
    # are p (p < r) or p + 1 in the sorted window
    rank = (windows < z[:, None, :]).sum(axis=1)  # (T, 2); NaN compares False
    rest = (count - 1)[:, None]

    def middle(pos: npt.NDArray[np.int64]) -> FloatArray:
        at = pos + (pos >= rank)
        taken: FloatArray = np.take_along_axis(windows, at[:, None, :], axis=1)[:, 0]
        return taken

    left_out: FloatArray = (middle((rest - 1) // 2) + middle(rest // 2)) / 2.0
    return out, left_out


def running_modes(t_s: FloatArray, z: FloatArray, half_s: float, R: FloatArray | None = None,
                  median: FloatArray | None = None) -> FloatArray:
    """The densest part of the positions within ``+-half_s`` of each time (T, 2),
    where that window holds more than 5 samples; elsewhere the running median.

    Each sample's density is its distance to the k-th nearest sample (itself
    included) within its own ``+-half_s``: a quarter of the ``n`` there, but at
    least 5 (``k = max(ceil(n / 4), 5)``), and its cluster the component-wise
    median of those k; a time's reference is the cluster of
    the densest sample in its window (ties: the earlier). With ``R``, distances
    are Mahalanobis under the pair's summed covariance: a bled depth puts its
    point nearer the camera, where stereo is more precise, and a few bled points
    can lie closer together in metres than the person's own, noisier samples; in
    units of their noise they do not.

    A median breaks down once half a window are outliers, and with a third of a
    track's depths bled on average some windows have most of them bled (39 of a
    simulated person's 60 in one): the median then lies among the bled points,
    and the smoothing passes fit them as a sprint. Bled depths scatter metres
    along the ray (20-70 % of the range, drawn anew each frame) while the
    person's samples stay within their noise and a second's walk, so the person
    is a full (20 Hz) window's tightest quarter while bled points are under ~3/4
    of it: the breakdown of the residual scale (the lower quartile,
    :func:`_inside`). A cluster is a median of at least 5, as a running median's
    window is: of fewer, bled depths whose factors happen to agree make one
    (three within 6 cm in the one-sided last half second of a simulated walk). A
    window of 5 is its own cluster, and a sparse track's (widened to 5 samples
    by index) can span seconds in which the person walks metres: there the
    running median stays.

    Args:
        t_s: (T,) strictly increasing times (s).
        z: (T, 2) positions (m).
        half_s: the window's half-width (s).
        R: (T, 2, 2) the positions' covariances (m^2), positive definite; None:
            Euclidean distances.
        median: :func:`running_median` of the same track, where already computed.
    """
    n = len(t_s)
    out = (running_median(t_s, z, half_s) if median is None else median).copy()
    lo = np.searchsorted(t_s, t_s - half_s, "left")
    count = np.searchsorted(t_s, t_s + half_s, "right") - lo
    dense = count > _MIN_WINDOW
    # a quarter, at least 5 (capped at n only for the rows left to the median)
    k = np.minimum(np.maximum(-(-count // 4), _MIN_WINDOW), count)
    if not dense.any():
        return out
    rows = np.arange(n)
    slot = np.arange(int(count.max()))
    inside = slot[None, :] < count[:, None]  # (T, W)
    at = np.minimum(lo[:, None] + slot[None, :], n - 1)  # each sample's window
    e, o = z[:, 0][at], z[:, 1][at]  # (T, W) east and north
    de, do = e - z[:, :1], o - z[:, 1:]
    if R is None:
        d2 = de ** 2 + do ** 2  # squared: only their order counts
    else:
        # squared Mahalanobis under the pair's summed covariance S = R_i + R_j
        r00, r11 = R[:, 0, 0], R[:, 1, 1]
        r01 = 0.5 * (R[:, 0, 1] + R[:, 1, 0])
        s00, s01, s11 = (r00[at] + r00[:, None], r01[at] + r01[:, None],
                         r11[at] + r11[:, None])
        d2 = (s11 * de ** 2 - 2.0 * s01 * de * do + s00 * do ** 2) / (s00 * s11 - s01 ** 2)
    d2[~inside] = np.inf
    nearest = np.argsort(d2, axis=1, kind="stable")[:, :int(k.max())]  # (T, K)
    radius = d2[rows, nearest[rows, k - 1]]
    radius[~dense] = np.inf
    densest = at[rows, np.argmin(np.where(inside, radius[at], np.inf), axis=1)][dense]
    # the clusters of the samples that are some window's densest: per axis, the
    # middle one (or two) of their k nearest
    used, which = np.unique(densest, return_inverse=True)
    ku = k[used]
    beyond = np.arange(nearest.shape[1])[None, :] >= ku[:, None]
    centre = np.empty((len(used), 2))
    for axis, values in enumerate((e, o)):
        members = np.sort(np.where(beyond, np.inf,
                                   np.take_along_axis(values[used], nearest[used], axis=1)),
                          axis=1)
        centre[:, axis] = (members[np.arange(len(used)), (ku - 1) // 2]
                           + members[np.arange(len(used)), ku // 2]) / 2.0
    out[dense] = centre[which]
    return out


@dataclass(frozen=True)
class RobustScale:
    """The robust residual scale of a track's earlier, folded part.

    A long track is smoothed a few seconds at a time when its history is folded
    (:mod:`pgg.grounding.fold`); the outlier decisions of each part use the lower
    quartile of the part's residual distances pooled with those of the parts
    before it, weighted by observations, as the whole track's quartile pools
    every observation. Alone, a part's quartile is noisy (a few seconds of
    residuals). What a part adds to the pool is the smallest of its own
    quartiles (:func:`_inliers`), never one from a pass that widened: a pass that
    accepted bled depths smooths through them, which widens every residual, and
    a pool fed that quartile widened the next part's threshold, which accepted
    more (on a simulated 120 s walker with a third of its depths bled, the folds
    came to accept 726 of 758 bled depths, smoothing the whole track 2).

    Attributes:
        quartile_sum_m: sum over the earlier parts of quartile (m) times weight.
        weight: their observations.
    """

    quartile_sum_m: float
    weight: int

    def pooled(self, quartile_m: float, n: int) -> float:
        """The pooled lower quartile (m) with a part of ``n`` distances whose own is
        ``quartile_m``."""
        return (self.quartile_sum_m + quartile_m * n) / (self.weight + n)


def _inside(d: FloatArray, config: KalmanConfig, scale: RobustScale | None = None,
            cap_m: float = math.inf) -> tuple[npt.NDArray[np.bool_], float, float]:
    """Distances within ``max(k sigma, floor)``, sigma from the lower quartile of ``d``
    (pooled with ``scale``, at most ``cap_m``); that quartile before pooling and the
    one used (m).

    For 2-D Gaussian residuals ``d`` is Rayleigh: its q-quantile is
    ``sigma sqrt(-2 ln(1 - q))``. The lower quartile stays among the inliers while
    outliers are fewer than ~3/4 of the samples (the median only below 1/2).
    """
    assert config.outlier_k is not None
    own = lower_quartile(d)
    q = min(own if scale is None else scale.pooled(own, len(d)), cap_m)
    sigma = q / math.sqrt(-2.0 * math.log1p(-_SIGMA_QUANTILE))
    inside: npt.NDArray[np.bool_] = d <= max(config.outlier_k * sigma, config.outlier_floor_m)
    return inside, own, q


def robust_inliers(t_s: npt.ArrayLike, z: npt.ArrayLike, R: npt.ArrayLike | None = None,
                   config: KalmanConfig | None = None) -> npt.NDArray[np.bool_]:
    """Which observations of a track are the person's (bool (T,)), for smoothing.

    First pass: distance of each position from the densest quarter of the
    positions within ``outlier_window_s`` (:func:`running_modes`; the running
    median where a window holds 5 samples or fewer); then ``outlier_passes``
    times: smooth the current inliers and take each position's distance from the
    smoothed trajectory (interpolated in time at the others). An observation is
    an inlier within ``max(outlier_k sigma, outlier_floor_m)``, sigma being the
    track's robust residual scale (:func:`_inside`): it is learned from the
    track, since the positions' covariances ``R`` also hold the pose error, which
    is common to the track's points and does not separate them. A smoothing pass may narrow
    the threshold, never widen it past the pass before's nor past the one of the
    distances from the running median without each point (which no threshold
    decided): residuals that grow from pass to pass grow because the smoothing
    went through accepted outliers, and where a third of a few seconds' depths
    bled, a widening threshold accepted more of them each pass. All True when
    ``outlier_k`` is None, for tracks under 5 samples, or when fewer than 2
    would remain.

    Args:
        t_s: (T,) strictly increasing times (s).
        z: (T, 2) positions, east/north (m).
        R: (T, 2, 2) position covariances (m^2) for the smoothing passes, or None.
        config: filter parameters.
    """
    cfg = config or KalmanConfig()
    t, zz = check_track(t_s, z)
    rr = measurement_noise(None if R is None else np.asarray(R), len(t), cfg)
    return _inliers(t, zz, rr, cfg)[0]


#: The last smoothing pass of :func:`_inliers`: its forward pass and smoothed means.
_Pass = tuple[smoother.FilterPass, FloatArray]


def _inliers(t: FloatArray, zz: FloatArray, rr: FloatArray, cfg: KalmanConfig,
             scale: RobustScale | None = None, prior: Prior | None = None,
             ) -> tuple[npt.NDArray[np.bool_], _Pass | None, float]:
    """:func:`robust_inliers` of a checked track and its (T, 2, 2) noise, the
    smoothing of those inliers where a pass already computed it (else None), and
    the smallest unpooled residual quartile (m) of the smoothing passes and the
    left-out running median (:func:`running_medians`), what the part adds to a
    :class:`RobustScale` (NaN: no decision). Every
    smoothing pass starts from ``prior`` where given (the running-median pass has
    none).

    A pass that keeps the inliers it was given ends the passes: every later one
    would smooth the same observations and decide the same again.
    """
    every = np.ones(len(t), dtype=bool)
    if cfg.outlier_k is None or len(t) < _MIN_WINDOW:
        return every, None, math.nan
    median, left_out = running_medians(t, zz, cfg.outlier_window_s)
    reference = running_modes(t, zz, cfg.outlier_window_s, rr, median)
    use = _inside(np.hypot(*(zz - reference).T), cfg, scale)[0]
    # the smoothing passes' bound: the quartile of the distances from the running
    # median without each point, which no threshold (nor any outlier one accepted)
    # moved; on outlier-free walkers at 1-20 Hz it changed at most 3 decisions in
    # 60-1200, where the median with the point is up to 5x (often inf x) too small
    own = lower_quartile(np.hypot(*(zz - left_out).T))
    cap = own if scale is None else scale.pooled(own, len(t))
    for _ in range(cfg.outlier_passes):
        if use.sum() < 2:
            break
        fp = _forward(t[use], zz[use], rr[use], cfg, prior)
        xs = smoother.smoothed_means(fp)
        pos = np.column_stack([np.interp(t, t[use], xs[:, 0]), np.interp(t, t[use], xs[:, 2])])
        again, own_again, cap = _inside(np.hypot(*(zz - pos).T), cfg, scale, cap)
        own = min(own, own_again)
        if np.array_equal(again, use):
            return use, (fp, xs), own
        use = again
    return (use, None, own) if use.sum() >= 2 else (every, None, math.nan)


def _check_prior(prior: Prior, t0_s: float) -> Prior:
    """``prior`` as float64 arrays, checked: finite, shapes (4,) and (4, 4), a
    symmetric positive-definite covariance, its time strictly before ``t0_s``."""
    t_p = float(prior.t_s)
    x = np.asarray(prior.x, dtype=np.float64)
    P = np.asarray(prior.P, dtype=np.float64)
    if x.shape != (4,) or P.shape != (4, 4):
        raise InvalidInput("prior", f"expected x (4,) and P (4, 4), got {x.shape} and "
                                    f"{P.shape}")
    if not (math.isfinite(t_p) and np.isfinite(x).all() and np.isfinite(P).all()):
        raise InvalidInput("prior", "must be finite")
    if not t_p < t0_s:
        raise InvalidInput("prior", f"its time {t_p!r} is not before the first "
                                    f"observation's {t0_s!r}")
    if not np.array_equal(P, P.T) or (np.linalg.eigvalsh(P) <= 0.0).any():
        raise InvalidInput("prior", "P must be symmetric positive definite")
    return Prior(t_p, x, P)


def smooth_track(t_s: npt.ArrayLike, z: npt.ArrayLike, R: npt.ArrayLike | None = None,
                 config: KalmanConfig | None = None, *,
                 scale: RobustScale | None = None, prior: Prior | None = None,
                 ) -> SpeedTrack:
    """Filter then RTS-smooth a whole track's inliers and return their speeds.

    Observations :func:`robust_inliers` rejects are left out: the result holds
    the times (and states) of the others only (all, with ``outlier_k`` None).

    Args:
        t_s: (T,) strictly increasing times (s).
        z: (T, 2) positions, east/north (m).
        R: (T, 2, 2) position covariances (m^2), or None for sigma_pos^2 I.
        config: filter parameters.
        scale: the robust residual scale of the track's part before these
            observations (a folded history), pooled into the outlier decisions.
        prior: the filtered state of the track's part before these observations
            (:attr:`pgg.grounding.fold.Folded.prior`), strictly before the first
            one: every smoothing pass starts from it instead of from the first
            observation with velocity 0. For the same inliers the smoothed states
            are then those of smoothing the whole track (both parts) up to the
            last observation given. None: start cold.

    Raises:
        InvalidInput: empty track, non-increasing times, NaN, bad shapes or a bad
            ``prior``.
    """
    cfg = config or KalmanConfig()
    t, zz = check_track(t_s, z)
    if len(t) == 0:
        raise InvalidInput("t_s", "a track needs at least one observation")
    rr = measurement_noise(None if R is None else np.asarray(R), len(t), cfg)
    seed = None if prior is None else _check_prior(prior, float(t[0]))
    use, done, quartile = _inliers(t, zz, rr, cfg, scale, seed)
    fp, xs_s = done or (_forward(t[use], zz[use], rr[use], cfg, seed), None)
    if xs_s is None:
        xs_s = smoother.smoothed_means(fp)
    Ps_s = smoother.smoothed_covariances(fp)
    speed, sigma = speed_kmh(xs_s, Ps_s)
    return SpeedTrack(t[use], xs_s, Ps_s, speed, sigma, use, quartile, fp.x, fp.P,
                      coherent(quartile, rr))
