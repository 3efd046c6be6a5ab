"""pgg.geo.pose: validation and interpolation (hand-worked and scipy Slerp as oracles)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from pgg.errors import InvalidInput
from pgg.geo import EnuFrame, PoseTrack

LAT0, LON0, ALT0 = 47.1410, 9.5209, 455.0
FRAME = EnuFrame(LAT0, LON0, ALT0)
GOOD: dict[str, Any] = {
    "t_s": [10.0, 11.0, 13.0], "lat_deg": [LAT0, LAT0 + 1e-4, LAT0 + 2e-4],
    "lon_deg": [LON0, LON0, LON0 + 1e-4], "alt_m": [ALT0, ALT0 + 1.0, ALT0 + 1.0],
    "roll_rad": [0.0, 0.0, 0.1], "pitch_rad": [0.0, 0.0, -0.1], "yaw_rad": [0.0, 1.0, 3.0],
    "sigma_pos_m": [1.0, 2.0, 4.0], "sigma_yaw_rad": [0.02, 0.04, 0.0],
}


def track(**override: Any) -> PoseTrack:
    return PoseTrack.from_rpy(**{**GOOD, **override})


def test_interpolation_hand_worked_midpoint() -> None:
    got = track().interpolate(FRAME, [10.5])
    ends = FRAME.from_geodetic(GOOD["lat_deg"][:2], GOOD["lon_deg"][:2], GOOD["alt_m"][:2])
    np.testing.assert_allclose(got.position_enu[0], ends.mean(axis=0), atol=1e-9)
    # yaw 0 -> 1 rad at zero roll/pitch: halfway is yaw 0.5 rad in the robot's own
    # ENU axes, turned into the frame's (the robot is 5.6 m north of its origin)
    c, s = np.cos(0.5), np.sin(0.5)
    at = FRAME.to_geodetic(got.position_enu)
    np.testing.assert_allclose(got.world_from_body_rot[0],
                               FRAME.from_local_axes(at[:, 0], at[:, 1])[0]
                               @ [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(got.world_from_body_rot[0], [[c, -s, 0], [s, c, 0], [0, 0, 1]],
                               atol=2e-6)  # 1.6e-4 rad per km
    assert got.sigma_pos_m[0] == pytest.approx(1.5)
    assert got.sigma_yaw_rad[0] == pytest.approx(0.03)


def test_interpolation_matches_scipy_slerp_and_samples() -> None:
    tr = track()
    tq = np.array([10.0, 10.25, 11.0, 12.0, 12.9, 13.0])
    got = tr.interpolate(FRAME, tq)
    key = Rotation.from_euler("ZYX", np.column_stack(
        [GOOD["yaw_rad"], GOOD["pitch_rad"], GOOD["roll_rad"]]))
    # scipy's slerp of the attitudes in the robot's ENU axes, turned into the frame's
    # (the turn itself is checked against PROJ in test_local_axes.py)
    at = FRAME.to_geodetic(got.position_enu)
    turned = FRAME.from_local_axes(at[:, 0], at[:, 1]) @ Slerp(GOOD["t_s"], key)(tq).as_matrix()
    np.testing.assert_allclose(got.world_from_body_rot, turned, atol=1e-10)
    samples = FRAME.from_geodetic(GOOD["lat_deg"], GOOD["lon_deg"], GOOD["alt_m"])
    np.testing.assert_allclose(got.position_enu[[0, 2, 5]], samples, atol=1e-9)
    np.testing.assert_allclose(got.sigma_pos_m, np.interp(tq, GOOD["t_s"], GOOD["sigma_pos_m"]))
    want = Rotation.from_matrix(turned).as_quat()
    np.testing.assert_allclose(got.quat_xyzw, want * np.where(want[:, 3:] < 0, -1, 1),
                               atol=1e-10)


@pytest.mark.parametrize(("t", "sample"), [(9.96, 0), (13.04, 2)])
def test_query_within_tolerance_is_clamped(t: float, sample: int) -> None:
    got = track().interpolate(FRAME, [t])
    want = FRAME.from_geodetic(GOOD["lat_deg"][sample], GOOD["lon_deg"][sample],
                               GOOD["alt_m"][sample])
    np.testing.assert_allclose(got.position_enu, want, atol=1e-9)


@pytest.mark.parametrize("t", [9.9, 13.2, np.nan])
def test_query_outside_span_rejected(t: float) -> None:
    with pytest.raises(InvalidInput) as info:
        track().interpolate(FRAME, [11.0, t])
    assert info.value.field == "t_query_s"
    assert "index 1" in info.value.reason


def test_single_sample_track_and_quaternion_input() -> None:
    one = PoseTrack.from_quaternions([5.0], [LAT0], [LON0], [ALT0], [[0, 0, 0, 2.0]], 1.0, 0.1)
    got = one.interpolate(FRAME, [4.99, 5.0, 5.03])
    np.testing.assert_allclose(got.position_enu, np.zeros((3, 3)), atol=1e-9)
    np.testing.assert_allclose(got.world_from_body_rot, np.broadcast_to(np.eye(3), (3, 3, 3)),
                               atol=1e-12)  # at the frame's origin: no turn
    assert len(one) == 1


@pytest.mark.parametrize(("override", "field", "index"), [
    ({"lat_deg": [LAT0, 90.5, LAT0]}, "pose.lat_deg", 1),
    ({"lat_deg": [LAT0, LAT0, np.nan]}, "pose.lat_deg", 2),
    ({"lon_deg": [-180.5, LON0, LON0]}, "pose.lon_deg", 0),
    ({"alt_m": [ALT0, np.inf, ALT0]}, "pose.alt_m", 1),
    ({"t_s": [10.0, 10.0, 13.0]}, "pose.t_s", 1),
    ({"t_s": [10.0, 12.0, 11.0]}, "pose.t_s", 2),
    ({"t_s": [10.0, np.nan, 11.0]}, "pose.t_s", 1),
    ({"sigma_pos_m": [1.0, -0.1, 1.0]}, "pose.sigma_pos_m", 1),
    ({"sigma_yaw_rad": [0.0, 0.0, -1e-3]}, "pose.sigma_yaw_rad", 2),
    ({"yaw_rad": [0.0, np.nan, 0.0]}, "pose.yaw_rad", 1),
    ({"roll_rad": [0.0, 0.0]}, "pose.roll_rad", None),
    ({"sigma_pos_m": [1.0, 1.0]}, "pose.sigma_pos_m", None),
])
def test_bad_pose_names_field_and_index(override: dict[str, Any], field: str,
                                        index: int | None) -> None:
    with pytest.raises(InvalidInput) as info:
        track(**override)
    assert info.value.field == field
    if index is not None:
        assert f"index {index}" in info.value.reason


def test_bad_quaternion_track() -> None:
    with pytest.raises(InvalidInput) as info:
        PoseTrack.from_quaternions([0.0, 1.0], [0, 0], [0, 0], [0, 0],
                                   [[0, 0, 0, 1], [0, 0, 0, 0]], 1.0, 0.1)
    assert info.value.field == "pose.quat_xyzw"
    with pytest.raises(InvalidInput) as info:
        PoseTrack.from_quaternions([], [], [], [], np.zeros((0, 4)), 1.0, 0.1)
    assert info.value.field == "pose.t_s"
