"""pgg.geo.rotations against scipy.spatial.transform and hand-worked examples."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from pgg.errors import InvalidInput
from pgg.geo import (
    matrix_to_quat,
    matrix_to_rpy,
    normalize_quaternions,
    quat_to_matrix,
    rotvec_to_matrix,
    rpy_to_matrix,
    slerp,
)

RNG = np.random.default_rng(7)
RANDOM_QUATS = RNG.normal(size=(200, 4))


def test_quat_to_matrix_matches_scipy_batched_and_unnormalized() -> None:
    want = Rotation.from_quat(RANDOM_QUATS).as_matrix()  # scipy is scalar-last (x, y, z, w)
    np.testing.assert_allclose(quat_to_matrix(RANDOM_QUATS * 3.7), want, atol=1e-12)


def test_matrix_to_quat_matches_scipy_up_to_sign() -> None:
    mats = Rotation.from_quat(RANDOM_QUATS).as_matrix()
    got = matrix_to_quat(mats)
    want = Rotation.from_quat(RANDOM_QUATS).as_quat()
    want = want * np.where(want[:, 3:] < 0, -1.0, 1.0)
    np.testing.assert_allclose(got, want, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, np.pi / 2, np.pi - 1e-7, np.pi])
@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, -2, 0.5)])
def test_matrix_quat_round_trip_edge_angles(angle: float, axis: tuple[float, ...]) -> None:
    rv = np.array(axis, dtype=float) / np.linalg.norm(axis) * angle
    mat = Rotation.from_rotvec(rv).as_matrix()
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(mat)), mat[None], atol=1e-12)


# Hand-worked: (roll, pitch, yaw), a body vector, where it points in ENU.
HAND_RPY = [
    ((0.0, 0.0, 0.0), (1, 0, 0), (1, 0, 0)),              # yaw 0 faces East
    ((0.0, 0.0, np.pi / 2), (1, 0, 0), (0, 1, 0)),        # yaw +90 deg (CCW) faces North
    ((0.0, 0.0, np.pi / 2), (0, 1, 0), (-1, 0, 0)),       # left of a north-facing robot is West
    ((0.0, 0.3, 0.0), (1, 0, 0), (np.cos(0.3), 0, -np.sin(0.3))),  # +pitch = nose down
    ((np.pi / 2, 0.0, 0.0), (0, 1, 0), (0, 0, 1)),        # +roll lifts the left side
    ((0.2, -0.1, 3.0), (0, 0, 0), (0, 0, 0)),
]


@pytest.mark.parametrize(("rpy", "body", "enu"), HAND_RPY)
def test_rpy_hand_worked(rpy: tuple[float, float, float], body: tuple[float, ...],
                         enu: tuple[float, ...]) -> None:
    r = rpy_to_matrix(*rpy)[0]
    np.testing.assert_allclose(r @ np.array(body, float), enu, atol=1e-12)


def test_rpy_matches_scipy_intrinsic_zyx_and_inverts() -> None:
    rpy = np.column_stack([RNG.uniform(-np.pi, np.pi, 300), RNG.uniform(-1.5, 1.5, 300),
                           RNG.uniform(-np.pi, np.pi, 300)])
    want = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_matrix()
    got = rpy_to_matrix(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(matrix_to_rpy(want), rpy, atol=1e-9)


def test_rpy_broadcasts_scalars() -> None:
    got = rpy_to_matrix(0.0, 0.0, np.array([0.0, np.pi / 2]))
    assert got.shape == (2, 3, 3)


def test_matrix_to_rpy_gimbal_lock_reconstructs_matrix() -> None:
    mat = Rotation.from_euler("ZYX", [0.7, np.pi / 2, 0.0]).as_matrix()
    rpy = matrix_to_rpy(mat)[0]
    np.testing.assert_allclose(rpy_to_matrix(*rpy)[0], mat, atol=1e-7)


def test_rotvec_matches_scipy_including_tiny_angles() -> None:
    rv = np.vstack([RNG.normal(size=(100, 3)), [[0, 0, 0], [1e-10, 0, 0], [0, 0, np.pi]]])
    np.testing.assert_allclose(rotvec_to_matrix(rv), Rotation.from_rotvec(rv).as_matrix(),
                               atol=1e-12)


def test_slerp_matches_scipy() -> None:
    q0 = Rotation.from_quat(RANDOM_QUATS[:50])
    q1 = Rotation.from_quat(RANDOM_QUATS[50:100])
    t = RNG.uniform(0, 1, 50)
    want = np.array([Slerp([0, 1], Rotation.concatenate([a, b]))(ti).as_matrix()
                     for a, b, ti in zip(q0, q1, t, strict=True)])
    got = quat_to_matrix(slerp(q0.as_quat(), q1.as_quat(), t))
    np.testing.assert_allclose(got, want, atol=1e-10)


def test_slerp_hand_worked_yaw_and_short_arc() -> None:
    # yaw 0 -> yaw 1 rad, halfway: yaw 0.5 rad, i.e. (0, 0, sin 0.25, cos 0.25).
    q0 = np.array([[0, 0, 0, 1.0]])
    q1 = np.array([[0, 0, np.sin(0.5), np.cos(0.5)]])
    np.testing.assert_allclose(slerp(q0, q1, 0.5), [[0, 0, np.sin(0.25), np.cos(0.25)]],
                               atol=1e-12)
    # -q1 is the same rotation; slerp must still take the 1 rad arc, not the 2 pi - 1 one.
    np.testing.assert_allclose(slerp(q0, -q1, 0.5), [[0, 0, np.sin(0.25), np.cos(0.25)]],
                               atol=1e-12)
    np.testing.assert_allclose(slerp(q1, q1, 0.3), q1, atol=1e-12)


@pytest.mark.parametrize(("quat", "why"), [
    ([0.0, 0.0, 0.0, 0.0], "zero norm"), ([np.nan, 0, 0, 1], "finite"), ([0, 0, 1], "shape"),
])
def test_bad_quaternions_name_field(quat: list[float], why: str) -> None:
    with pytest.raises(InvalidInput) as info:
        quat_to_matrix(quat, "body_from_camera.rotation_xyzw")
    assert info.value.field == "body_from_camera.rotation_xyzw"
    assert why in info.value.reason
    with pytest.raises(InvalidInput) as info:
        normalize_quaternions(quat)
    assert info.value.field == "rotation_xyzw"


def test_bad_matrix_and_angles() -> None:
    with pytest.raises(InvalidInput) as info:
        matrix_to_quat(np.full((3, 3), np.nan))
    assert info.value.field == "rotation"
    with pytest.raises(InvalidInput) as info:
        rpy_to_matrix(0.0, np.inf, 0.0)
    assert info.value.field == "pitch_rad"
    with pytest.raises(InvalidInput) as info:
        rpy_to_matrix([0.0, 1.0], 0.0, [0.0, 1.0, 2.0])
    assert info.value.field == "yaw_rad"
    with pytest.raises(InvalidInput) as info:
        slerp([0, 0, 0, 1], [0, 0, 0, 1], np.nan)
    assert info.value.field == "t"
