"""Box Kalman filter, IoU and thresholded assignment against independent references."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from filterpy.kalman import predict as fp_predict
from filterpy.kalman import update as fp_update

from pgg.tracking import box_kalman as kf
from pgg.tracking.matching import iou_matrix, linear_assignment


def test_iou_hand_worked() -> None:
    a = np.array([[0.0, 0.0, 2.0, 2.0], [0.0, 0.0, 1.0, 1.0]])
    b = np.array([[1.0, 1.0, 3.0, 3.0], [5.0, 5.0, 6.0, 6.0], [0.0, 0.0, 2.0, 2.0]])
    # overlap 1x1 of two 2x2 boxes: 1 / (4 + 4 - 1); the unit box inside the 2x2: 1/4
    np.testing.assert_allclose(iou_matrix(a, b), [[1 / 7, 0.0, 1.0], [0.0, 0.0, 0.25]])
    assert iou_matrix(a, np.empty((0, 4))).shape == (2, 0)


def _brute_force(cost: np.ndarray, limit: float) -> float:
    """Best total of ``sum(matched cost) + limit / 2 * unmatched rows and cols``."""
    m, n = cost.shape
    best = (m + n) * limit / 2
    for k in range(1, min(m, n) + 1):
        for rows in itertools.combinations(range(m), k):
            for cols in itertools.permutations(range(n), k):
                c = cost[list(rows), list(cols)]
                if (c <= limit).all():
                    best = min(best, c.sum() + (m + n - 2 * k) * limit / 2)
    return float(best)


@pytest.mark.parametrize("seed", range(20))
def test_linear_assignment_is_optimal_under_the_limit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m, n = rng.integers(1, 5, size=2)
    cost, limit = rng.uniform(0, 1, (m, n)), 0.6
    matches, un_r, un_c = linear_assignment(cost, limit)
    assert (cost[matches[:, 0], matches[:, 1]] <= limit).all()
    assert sorted([*matches[:, 0], *un_r]) == list(range(m))
    assert sorted([*matches[:, 1], *un_c]) == list(range(n))
    total = cost[matches[:, 0], matches[:, 1]].sum() + (m + n - 2 * len(matches)) * limit / 2
    assert total == pytest.approx(_brute_force(cost, limit))


def test_linear_assignment_empty() -> None:
    matches, un_r, un_c = linear_assignment(np.empty((0, 3)), 0.8)
    assert matches.shape == (0, 2) and un_r.tolist() == [] and un_c.tolist() == [0, 1, 2]


def test_box_kalman_matches_filterpy() -> None:
    """Vectorized predict/update against filterpy's functional filter, per track."""
    rng = np.random.default_rng(1)
    z0 = np.c_[rng.uniform(50, 500, (3, 2)), rng.uniform(0.3, 0.6, 3), rng.uniform(50, 200, 3)]
    x, P = kf.initiate(z0)
    H = np.eye(4, 8)
    for _ in range(4):
        z = x[:, :4] + rng.normal(0, 2, (3, 4)) * [1, 1, 0.01, 1]
        xs, Ps = kf.predict(x, P)
        xu, Pu = kf.update(xs, Ps, z)
        for i in range(3):
            h = x[i, 3]
            q = np.r_[[h / 20, h / 20, 1e-2, h / 20], [h / 160, h / 160, 1e-5, h / 160]] ** 2
            xp, Pp = fp_predict(x[i], P[i], kf.F, np.diag(q))
            hp = xp[3]
            R = np.diag(np.array([hp / 20, hp / 20, 1e-1, hp / 20]) ** 2)
            xe, Pe = fp_update(xp, Pp, z[i], R, H)
            np.testing.assert_allclose(xs[i], xp, rtol=1e-12)
            np.testing.assert_allclose(xu[i], xe, rtol=1e-9)
            np.testing.assert_allclose(Pu[i], Pe, rtol=1e-6, atol=1e-9)
        x, P = xu, Pu


def test_box_conversions_round_trip() -> None:
    b = np.array([[10.0, 20.0, 50.0, 120.0]])
    xyah = kf.xyxy_to_xyah(b)
    np.testing.assert_allclose(xyah, [[30.0, 70.0, 0.4, 100.0]])
    np.testing.assert_allclose(kf.xyah_to_xyxy(xyah), b)


def test_packed_rows_round_trip_and_keep_p_block_diagonal() -> None:
    rng = np.random.default_rng(2)
    z = np.c_[rng.uniform(50, 500, (4, 2)), rng.uniform(0.3, 0.6, 4), rng.uniform(50, 200, 4)]
    x, P = kf.initiate(z)
    for _ in range(3):
        x, P = kf.update(*kf.predict(x, P), z + rng.normal(0, 1, z.shape))
    # F, Q, R and P0 never couple two coordinates: only the 2 x 2 blocks are non-zero
    block = np.zeros((8, 8), np.bool_)
    for j in range(4):
        block[np.ix_([j, j + 4], [j, j + 4])] = True
    assert (P[:, ~block] == 0.0).all()
    x2, P2 = kf.unpack(kf.pack(x, P))
    assert np.array_equal(x2, x) and np.array_equal(P2, P)
    assert np.array_equal(P2, P2.transpose(0, 2, 1))
