"""pgg.geo.transforms against 4x4 homogeneous matrices and the documented mounting."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pgg.errors import InvalidInput
from pgg.geo import OPTICAL_TO_BODY_XYZW, Rigid, RigidBatch

RNG = np.random.default_rng(11)


def homogeneous(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, t
    return m


def random_rigid() -> tuple[np.ndarray, np.ndarray]:
    return Rotation.random(random_state=RNG).as_matrix(), RNG.normal(size=3)


@pytest.mark.parametrize(("cam_axis", "body_axis"), [
    ((0, 0, 1), (1, 0, 0)),    # camera z forward = body x
    ((1, 0, 0), (0, -1, 0)),   # camera x right   = body -y
    ((0, 1, 0), (0, 0, -1)),   # camera y down    = body -z
])
def test_default_optical_to_body_mounting(cam_axis: tuple[int, ...],
                                          body_axis: tuple[int, ...]) -> None:
    body_from_camera = Rigid.from_quaternion([0.3, 0.0, 1.2], OPTICAL_TO_BODY_XYZW)
    np.testing.assert_allclose(body_from_camera.rotate(np.array(cam_axis, float)),
                               [body_axis], atol=1e-15)
    np.testing.assert_allclose(body_from_camera.apply(np.array(cam_axis, float)),
                               [np.add(body_axis, (0.3, 0.0, 1.2))], atol=1e-15)


def test_compose_inverse_apply_match_homogeneous_matrices() -> None:
    (ra, ta), (rb, tb) = random_rigid(), random_rigid()
    a, b = Rigid(ra, ta), Rigid(rb, tb)
    pts = RNG.normal(size=(10, 3))
    want = (homogeneous(ra, ta) @ homogeneous(rb, tb) @ np.c_[pts, np.ones(10)].T).T[:, :3]
    np.testing.assert_allclose(a.compose(b).apply(pts), want, atol=1e-12)
    inv = np.linalg.inv(homogeneous(ra, ta))
    np.testing.assert_allclose(a.inverse().apply(pts), (inv[:3, :3] @ pts.T).T + inv[:3, 3],
                               atol=1e-12)
    np.testing.assert_allclose(a.compose(a.inverse()).apply(pts), pts, atol=1e-12)
    np.testing.assert_allclose(Rigid.identity().apply(pts), pts)


def test_batch_matches_per_pose_homogeneous() -> None:
    poses = [random_rigid() for _ in range(6)]
    batch = RigidBatch(np.array([p[0] for p in poses]), np.array([p[1] for p in poses]))
    shared = Rigid(*random_rigid())
    pts = RNG.normal(size=(6, 3))
    hom = [homogeneous(*p) for p in poses]
    want = np.array([(h @ np.r_[p, 1.0])[:3] for h, p in zip(hom, pts, strict=True)])
    np.testing.assert_allclose(batch.apply(pts), want, atol=1e-12)
    hs = homogeneous(shared.rotation, shared.translation)
    want_c = np.array([(h @ hs @ np.r_[p, 1.0])[:3] for h, p in zip(hom, pts, strict=True)])
    np.testing.assert_allclose(batch.compose(shared).apply(pts), want_c, atol=1e-12)
    np.testing.assert_allclose(batch.compose(batch.inverse()).apply(pts), pts, atol=1e-12)
    np.testing.assert_allclose(batch.rotate(pts), np.einsum("nij,nj->ni", batch.rotations, pts))
    assert len(batch) == 6
    np.testing.assert_allclose(batch[2].apply(pts[2]), want[2:3], atol=1e-12)


@pytest.mark.parametrize(("rotation", "translation", "field"), [
    (np.eye(3) * 2.0, np.zeros(3), "rotation"),
    (np.diag([1.0, 1.0, -1.0]), np.zeros(3), "rotation"),   # a reflection
    (np.full((3, 3), np.nan), np.zeros(3), "rotation"),
    (np.eye(2), np.zeros(3), "rotation"),
    (np.eye(3), [0.0, np.inf, 0.0], "translation"),
    (np.eye(3), [0.0, 0.0], "translation"),
])
def test_bad_rigid_names_field(rotation: np.ndarray, translation: list[float],
                               field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        Rigid(rotation, np.asarray(translation))
    assert info.value.field == field


def test_bad_batch_and_quaternion() -> None:
    with pytest.raises(InvalidInput) as info:
        RigidBatch(np.stack([np.eye(3), 2 * np.eye(3)]), np.zeros((2, 3)))
    assert info.value.field == "rotations"
    assert "index 1" in info.value.reason
    with pytest.raises(InvalidInput) as info:
        RigidBatch(np.stack([np.eye(3)]), np.zeros((2, 3)))
    assert info.value.field == "translations"
    with pytest.raises(InvalidInput) as info:
        RigidBatch(np.stack([np.eye(3)] * 2), np.zeros((2, 3))).apply(np.zeros((3, 3)))
    assert info.value.field == "points"
    with pytest.raises(InvalidInput) as info:
        Rigid.from_quaternion([0, 0, 0], [0, 0, 0, 0])
    assert info.value.field == "rotation_xyzw"
