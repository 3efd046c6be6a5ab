"""Per-update log-likelihoods of the association filter (vectorized over rows).

Every hypothesis of one observation is scored on one scale, the log of an
unnormalized kernel of the squared normalized distance ``q``:

- candidate rows: ``q = d^2 / sigma_m^2`` (paper), or under ``mahalanobis``
  ``q = off^T S^-1 off`` with ``S = Sigma_obs + sigma_map_m^2 I``;
- a candidate absent from the update (out of range) gets ``q_R``, the ``q`` of a
  point at the search radius ``r`` (:func:`search_radius_m`): ``r^2 / sigma_m^2``,
  or ``r^2 / lambda_max(S)`` (the most lenient direction). In-range rows are
  clipped at ``q_R`` too, so the out-of-range likelihood is a lower bound of
  every candidate's likelihood and a distance of 1e12 m is the same as "not in
  range";
- the null hypothesis gets ``q = null_sigmas^2`` (but never less than the
  out-of-range likelihood, so a very uncertain observation stays neutral).

Under ``depth_bleed`` an observation is a mixture of depth hypotheses
(:func:`bleed_samples`): the observed point (weight ``1 - beta``) and the point
moved farther along the camera ray to each slice of the bleed factor (weight
``beta / K`` each). Rows then carry ``depth_sample``, the hypothesis their
distance was measured from, and a candidate scores the best of its weighted
hypotheses (a max-mixture, Olson & Agarwal 2012); its floor is the best
weighted floor.

Under ``ground_height`` (observations with heights) every "in the map"
hypothesis also scores the point's height above the local ground
(:func:`height_log_likelihood`), each depth hypothesis at its own point along the
ray, and the null hypothesis scores a mixture of "unmapped way on the ground" and
"false positive anywhere in height". These terms are normalized densities: they
differ between the null and the candidates, so no constant cancels.

Kernels: Gaussian ``log L = -q / 2`` (the paper: ``L(d) = exp(-d^2 / (2 sigma^2))``),
or with ``heavy_tail`` the 2D Student-t ``log L = -(nu + 2) / 2 * log1p(q / nu)``.
Because the kernel of one observation is shared by all its hypotheses, its
normalization constant (which depends on ``S``) cancels and is left out.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.grounding.config import AssociationConfig
from pgg.grounding.observations import CandidateRows, Observations

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def log_kernel(q: FloatArray, config: AssociationConfig) -> FloatArray:
    """Log-likelihood of squared normalized distances ``q`` (any shape, >= 0)."""
    if config.heavy_tail:
        nu = config.student_nu
        out: FloatArray = -(nu + 2.0) / 2.0 * np.log1p(q / nu)
        return out
    return -0.5 * q


def height_log_likelihood(height_m: FloatArray, range_m: FloatArray,
                          config: AssociationConfig, hidden_prob: float = 0.0,
                          hidden_span_m: float = 1.0) -> tuple[FloatArray, FloatArray]:
    """Log-densities (1/m) of path points' heights above the ground (``ground_height``).

    A true path point lies on the ground: ``h ~ N(0, s^2)`` with
    ``s^2 = height_sigma_m^2 + (ground_slope * range_m)^2`` (under ``heavy_tail`` a
    Student-t with ``student_nu`` and scale ``s``). The null hypothesis ("not in
    the map") is an unmapped way, with that same density, or with weight
    ``w = height_null_weight`` a false positive, uniform over ``height_null_span_m``.
    With ``hidden_prob`` > 0 (a facade's foot, ``facade_foot``) the point is on the
    ground with probability ``1 - hidden_prob`` and else hidden behind a nearer
    object, anywhere in ``[0, hidden_span_m]`` above the ground (uniform): a foot
    may float, never sink.

    Args:
        height_m: (N,) height of each point above the ground (m).
        range_m: (N,) horizontal range from the camera (m).
        config: association parameters.
        hidden_prob: probability in [0, 1) that the point lies above the ground.
        hidden_span_m: height range (m) of a hidden point, > 0.

    Returns:
        ``(ll_ground (N,), ll_null (N,))``: ``log p(h | on the ground)`` and
        ``log((1 - w) p(h | on the ground) + w / span)``.
    """
    var = config.height_sigma_m ** 2 + (config.ground_slope * range_m) ** 2
    ground: FloatArray = -0.5 * np.log(2.0 * math.pi * var) - 0.5 * height_m ** 2 / var
    if hidden_prob > 0.0:
        above = (height_m >= 0.0) & (height_m <= hidden_span_m)
        hid = np.where(above, math.log(hidden_prob / hidden_span_m), -np.inf)
        ground = np.logaddexp(math.log1p(-hidden_prob) + ground, hid)
    w = config.height_null_weight
    null: FloatArray = np.logaddexp(math.log1p(-w) + ground,
                                    math.log(w / config.height_null_span_m))
    return ground, null


def _height_terms(obs: Observations, config: AssociationConfig
                  ) -> tuple[FloatArray, FloatArray] | None:
    """:func:`height_log_likelihood` of every observation, or None (no heights / off)."""
    on = config.facade_foot if obs.height_is_foot else config.ground_height
    if not on or obs.height_m is None or obs.camera_enu is None:
        return None
    ray = obs.point_enu - obs.camera_enu
    rng = np.hypot(ray[:, 0], ray[:, 1])
    if obs.height_is_foot:
        return height_log_likelihood(obs.height_m, rng, config, config.foot_hidden_prob,
                                     config.foot_hidden_span_m)
    return height_log_likelihood(obs.height_m, rng, config)


def _s_matrix(cov: FloatArray, config: AssociationConfig
              ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``S = Sigma_obs + sigma_map^2 I`` as (s_ee, s_en, s_nn) and its largest eigenvalue."""
    # Observation and map geometry errors add.
    s_ee = cov[:, 0, 0] + config.sigma_map_m ** 2
    s_en = cov[:, 0, 1]
    s_nn = cov[:, 1, 1] + config.sigma_map_m ** 2
    lam_max = 0.5 * (s_ee + s_nn) + np.hypot(0.5 * (s_ee - s_nn), s_en)
    return s_ee, s_en, s_nn, lam_max


def search_radius_m(obs: Observations, config: AssociationConfig) -> FloatArray:
    """Candidate search radius (N,) metres of each observation.

    ``radius_m`` for the fixed-sigma model; under ``mahalanobis``
    ``radius_sigmas * sqrt(lambda_max(S))`` clipped to ``[min_radius_m, radius_m]``.
    """
    if config.mahalanobis and obs.cov_enu is not None:
        lam_max = _s_matrix(obs.cov_enu, config)[3]
        lo = min(config.min_radius_m, config.radius_m)
        out: FloatArray = np.clip(config.radius_sigmas * np.sqrt(lam_max), lo, config.radius_m)
        return out
    return np.full(len(obs), config.radius_m)


def bleed_samples(config: AssociationConfig) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Depth hypotheses of one detection under ``depth_bleed``.

    A box-prompted mask's median depth falls on a nearer occluder now and then
    (a tree, a parked car, the ground of a nearer way): the reported depth is
    ``b z`` with ``b ~ U(bleed_factor_min, bleed_factor_max)``, so the object
    lies along the same camera ray at ``s = 1 / b`` times the observed range --
    never nearer. The range of ``b`` is cut into ``K = bleed_samples`` equal
    slices; slice k stands for its midpoint ``b_k``.

    Returns:
        ``(scale (K+1,), log_weight (K+1,), scale_sd (K+1,))``: hypothesis 0 is
        the observed point (scale 1, weight ``1 - bleed_prob``, sd 0); hypothesis
        k >= 1 has range scale ``1 / b_k``, weight ``bleed_prob / K`` and the
        1-sigma spread of ``1 / b`` over its slice (``width / sqrt(12)``), which
        keeps the slices' kernels overlapping along the ray.
    """
    k = config.bleed_samples
    lo, hi = config.bleed_factor_min, config.bleed_factor_max
    edges = lo + (hi - lo) * np.arange(k + 1) / k
    mid = 0.5 * (edges[:-1] + edges[1:])
    scale = np.concatenate([[1.0], 1.0 / mid])
    log_w = np.concatenate([[math.log1p(-config.bleed_prob)],
                            np.full(k, math.log(config.bleed_prob / k))])
    sd = np.concatenate([[0.0], (1.0 / edges[:-1] - 1.0 / edges[1:]) / math.sqrt(12.0)])
    return scale, log_w, sd


def bleed_observations(obs: Observations, config: AssociationConfig) -> Observations:
    """The ``K + 1`` depth hypotheses of every observation, as ``(K + 1) N`` observations.

    Row ``k N + o`` is observation o under hypothesis k (:func:`bleed_samples`):
    its point moved to ``cam + s_k (p - cam)`` and its covariance
    ``s_k^2 Sigma + (sd_k rho)^2 u u^T`` (``rho``: observed horizontal range,
    ``u``: the ray's unit vector) -- the depth error grows with the range, and
    the slice's spread lies along the ray; its height above the ground moves
    along the ray too, ``hc + s_k (h - hc)`` (``hc``: the camera's height). Track,
    time, camera and bearing interval are the observation's own.

    Raises:
        InvalidInput: ``obs`` has no camera positions (no ray to move along).
    """
    if obs.camera_enu is None:
        raise InvalidInput("observations.camera_enu", "depth_bleed needs camera positions")
    scale, _, sd = bleed_samples(config)
    h = len(scale)
    ray = obs.point_enu - obs.camera_enu
    rho = np.hypot(ray[:, 0], ray[:, 1])
    u = np.divide(ray, rho[:, None], out=np.zeros_like(ray), where=rho[:, None] > 0.0)
    point = (obs.camera_enu[None] + scale[:, None, None] * ray[None]).reshape(-1, 2)
    cov = None
    if obs.cov_enu is not None:
        along = (sd[:, None] * rho[None]) ** 2  # (K+1, N)
        cov = (scale[:, None, None, None] ** 2 * obs.cov_enu[None]
               + along[:, :, None, None] * (u[:, :, None] * u[:, None, :])[None]
               ).reshape(-1, 2, 2)
        cov = 0.5 * (cov + cov.transpose(0, 2, 1))  # exactly symmetric

    def tile(a: FloatArray | None) -> FloatArray | None:
        return None if a is None else np.tile(a, (h,) + (1,) * (a.ndim - 1))

    height = None
    if obs.height_m is not None and obs.camera_height_m is not None:
        hc = obs.camera_height_m
        height = (hc[None] + scale[:, None] * (obs.height_m - hc)[None]).reshape(-1)
    return Observations(np.tile(obs.track_index, h), np.tile(obs.t_s, h), point, cov,
                        tile(obs.camera_enu), tile(obs.az_min_rad), tile(obs.az_max_rad),
                        height, tile(obs.camera_height_m), obs.height_is_foot)


def _squared_distances(obs: Observations, oi: IntArray, rows: CandidateRows,
                       config: AssociationConfig) -> tuple[FloatArray, FloatArray]:
    """``q`` of every row (against observation ``oi``) and ``q_R`` of every observation."""
    n = len(obs)
    dist = rows.distance_m
    half = rows.half_width_m if config.path_areas else None
    if half is not None:
        dist = np.maximum(dist - half, 0.0)
    cov = obs.cov_enu if config.mahalanobis else None
    if cov is None:
        q = (dist / config.sigma_m) ** 2
        q_r = np.full(n, (config.radius_m / config.sigma_m) ** 2)
    else:
        s_ee, s_en, s_nn, lam_max = _s_matrix(cov, config)
        det = s_ee * s_nn - s_en ** 2
        q_r = search_radius_m(obs, config) ** 2 / lam_max
        if rows.offset_enu is None:
            q = dist ** 2 / (0.5 * (s_ee + s_nn))[oi]
        else:
            off_e, off_n = rows.offset_enu[:, 0], rows.offset_enu[:, 1]
            if half is not None:
                norm = np.hypot(off_e, off_n)
                scale = np.divide(np.maximum(norm - half, 0.0), norm,
                                  out=np.zeros_like(norm), where=norm > 0.0)
                off_e, off_n = off_e * scale, off_n * scale
            # off^T S^-1 off with the closed-form 2x2 inverse [[s_nn, -s_en], [-s_en, s_ee]]/det
            q = (s_nn[oi] * off_e ** 2 - 2.0 * s_en[oi] * off_e * off_n
                 + s_ee[oi] * off_n ** 2) / det[oi]
    q = np.minimum(np.maximum(q, 0.0), q_r[oi])
    return q, q_r


def log_likelihoods(obs: Observations, rows: CandidateRows, config: AssociationConfig
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Score every candidate row, the out-of-range floor and the null hypothesis.

    Args:
        obs: N observations.
        rows: M candidate rows (``rows.obs_index`` indexes ``obs``); with
            ``depth_sample`` set (``depth_bleed``), each row's distance is from that
            depth hypothesis of its observation (:func:`bleed_observations`, or
            ``rows.hypotheses`` where the rows carry them).
        config: association parameters.

    Returns:
        ``(ll_rows (M,), ll_floor (N,), ll_null (N,))``, all finite, with
        ``ll_rows >= ll_floor[rows.obs_index]``.

    Raises:
        InvalidInput: rows with ``depth_sample`` but ``depth_bleed`` off.
    """
    n, oi = len(obs), rows.obs_index
    if rows.depth_sample is not None:
        if not config.depth_bleed:
            raise InvalidInput("candidates.depth_sample", "needs config.depth_bleed")
        _, log_w, _ = bleed_samples(config)
        if len(rows) and int(rows.depth_sample.max()) >= len(log_w):
            raise InvalidInput("candidates.depth_sample", f"must be < {len(log_w)} "
                                                          "(config.bleed_samples + 1)")
        # the candidate query measured the rows from these hypotheses already
        hyp = rows.hypotheses if rows.hypotheses is not None else bleed_observations(obs, config)
        q, q_r = _squared_distances(hyp, rows.depth_sample * n + oi, rows, config)
        ll = log_w[rows.depth_sample] + log_kernel(q, config)
        per_hyp = log_w[:, None] + log_kernel(q_r, config).reshape(len(log_w), n)
        null_weight: FloatArray | float = float(log_w[0])
        heights = _height_terms(hyp, config)
        if heights is not None:
            ground = heights[0].reshape(len(log_w), n)
            ll = ll + ground[rows.depth_sample, oi]
            per_hyp = per_hyp + ground
            # An unmapped way takes its best depth hypothesis, as a candidate does.
            best = np.max(log_w[:, None] + ground, axis=0) - log_w[0]
            w = config.height_null_weight
            null_weight = log_w[0] + np.logaddexp(
                math.log1p(-w) + best, math.log(w / config.height_null_span_m))
        ll_floor = np.max(per_hyp, axis=0)
    else:
        q, q_r = _squared_distances(obs, oi, rows, config)
        ll = log_kernel(q, config)
        ll_floor = log_kernel(q_r, config)
        null_weight = 0.0
        heights = _height_terms(obs, config)
        if heights is not None:
            ll = ll + heights[0][oi]
            ll_floor = ll_floor + heights[0]
            null_weight = heights[1]
    if config.visibility:
        if rows.occluded is not None:
            ll = ll + math.log(config.occluded_penalty) * rows.occluded
        if rows.bearing_miss is not None:
            ll = ll + math.log(config.bearing_penalty) * rows.bearing_miss
    if config.path_wedge and rows.wedge_coverage is not None:
        ll = ll + math.log(config.wedge_penalty) * (1.0 - rows.wedge_coverage)
    if config.mask_leak and rows.leaked is not None:
        ll = ll + math.log(config.mask_leak_prob) * rows.leaked
    if config.surface_extent and rows.log_extent is not None:
        ll = ll - rows.log_extent
    ll = np.maximum(ll, ll_floor[oi])
    null_q = np.full(n, config.null_sigmas ** 2)
    ll_null = np.maximum(null_weight + log_kernel(null_q, config), ll_floor)
    return ll, ll_floor, ll_null
