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

Kernels: Gaussian ``log L = -q / 2`` (the paper: ``L(d) = exp(-d^2 / (2 sigma^2))``),
or with ``heavy_tail`` the 2D Student-t ``log L = -(nu + 2) / 2 * log1p(q / nu)``.
Because the kernel of one observation is shared by all its hypotheses, its
normalization constant (which depends on ``S``) cancels and is left out.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from pgg.grounding.config import AssociationConfig
from pgg.grounding.observations import CandidateRows, Observations

FloatArray = npt.NDArray[np.float64]


def log_kernel(q: FloatArray, config: AssociationConfig) -> FloatArray:
    """Log-likelihood of squared normalized distances ``q`` (any shape, >= 0)."""
    if config.heavy_tail:
        nu = config.student_nu
        out: FloatArray = -(nu + 2.0) / 2.0 * np.log1p(q / nu)
        return out
    return -0.5 * q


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


def log_likelihoods(obs: Observations, rows: CandidateRows, config: AssociationConfig
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Score every candidate row, the out-of-range floor and the null hypothesis.

    Args:
        obs: N observations.
        rows: M candidate rows (``rows.obs_index`` indexes ``obs``).
        config: association parameters.

    Returns:
        ``(ll_rows (M,), ll_floor (N,), ll_null (N,))``, all finite, with
        ``ll_rows >= ll_floor[rows.obs_index]``.
    """
    n, oi = len(obs), rows.obs_index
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
    ll_floor = log_kernel(q_r, config)
    ll = log_kernel(q, config)
    if config.visibility:
        if rows.occluded is not None:
            ll = ll + math.log(config.occluded_penalty) * rows.occluded
        if rows.bearing_miss is not None:
            ll = ll + math.log(config.bearing_penalty) * rows.bearing_miss
        ll = np.maximum(ll, ll_floor[oi])
    null_q = np.full(n, config.null_sigmas ** 2)
    ll_null = np.maximum(log_kernel(null_q, config), ll_floor)
    return ll, ll_floor, ll_null
