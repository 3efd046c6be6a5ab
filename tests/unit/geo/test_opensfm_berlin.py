"""Real camera + GNSS data: OpenSfM's Berlin example (see tests/data/opensfm_berlin).

OpenSfM conventions used here: the world is the topocentric (ENU) frame at the
reconstruction's ``reference_lla``; a shot maps ``x_cam = R(rotation) X +
translation`` with ``rotation`` an axis-angle vector and the camera frame is
the optical one (x right, y down, z forward); the perspective camera maps
``n = focal * (1 + k1 r^2 + k2 r^4) * (x/z, y/z)`` in normalized image
coordinates (pixels / max(width, height), origin at the image centre). So our
CameraModel has ``fx = fy = focal * 3264``, ``cx = w/2``, ``cy = h/2`` and
distortion ``(k1, k2, 0, 0, 0)``; predictions are compared in normalized units
and errors converted to pixels by multiplying by 3264.

What the data allow (measured, 3 GCP observations in 3 shots):

* Raw reprojection of the GCPs as given: 330-2415 px. The GCP altitudes
  (12.9-14.9 m) cannot be in the reconstruction's vertical reference: the
  cameras sit at z ~ 31 m (phone GPS altitudes 27-39 m, i.e. above sea level,
  Berlin Mitte's ground is ~34 m) and look up ~30 deg, yet the GCPs image
  *above* the principal point, so in that reference they would be 17 m below
  the cameras. The GCP heights are heights above the ground.
* With one common vertical offset fitted (1 parameter, 6 residuals): offset
  33.9 m (= the ground's height above sea level, as expected), reprojection
  error median 101 px, max 161 px (2839 px focal, so 2-3 deg).
* That residual is what the geo-registration allows: the reconstruction is
  anchored to phone GNSS with ``gps_dop`` = 5 m (OpenSfM's GPS prior sigma,
  metres) and the cameras' GPS fixes differ from their reconstructed centres
  by 4-9 m (3D). A 5 m position error seen at the GCP's range r is
  ``focal_px * 5 / r`` px (310-360 px here), the tolerance asserted per
  observation; likewise the bearing tolerance is ``atan(5 / r_horizontal)``
  (6.5-8.0 deg; measured 1.3-3.0 deg).
* The two-view check does not depend on geo-registration: two shots' rays
  through the same hand-clicked GCP must nearly meet; measured closest
  approach 6.0 and 1.5 px, tolerance 10 px (a few px of click precision).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from pgg.geo import CameraModel, EnuFrame, Rigid, rotvec_to_matrix

DATA = Path(__file__).resolve().parents[2] / "data" / "opensfm_berlin"
GPS_SIGMA_KEY = "gps_dop"


@pytest.fixture(scope="module")
def recon() -> dict[str, Any]:
    data: list[dict[str, Any]] = json.loads((DATA / "reconstruction_example.json").read_text())
    assert len(data) == 1
    return data[0]


@pytest.fixture(scope="module")
def gcps() -> list[dict[str, Any]]:
    points: list[dict[str, Any]] = json.loads(
        (DATA / "ground_control_points.json").read_text())["points"]
    return points


def camera_of(recon: dict[str, Any]) -> tuple[CameraModel, float]:
    (cam,) = recon["cameras"].values()
    assert cam["projection_type"] == "perspective"
    size = float(max(cam["width"], cam["height"]))
    f_px = cam["focal"] * size
    return CameraModel(cam["width"], cam["height"], f_px, f_px, cam["width"] / 2.0,
                       cam["height"] / 2.0, (cam["k1"], cam["k2"], 0.0, 0.0, 0.0)), size


def cam_from_world(shot: dict[str, Any]) -> Rigid:
    return Rigid(rotvec_to_matrix(shot["rotation"])[0], np.asarray(shot["translation"]))


def observations(recon: dict[str, Any], gcps: list[dict[str, Any]]
                 ) -> list[tuple[np.ndarray, dict[str, Any], np.ndarray]]:
    """(GCP ENU position (3,), shot, observed normalized projection (2,)) for each GCP with
    a position, in each shot that observes it."""
    ref = recon["reference_lla"]
    frame = EnuFrame(ref["latitude"], ref["longitude"], ref["altitude"])
    out = []
    for point in gcps:
        if "position" not in point:
            continue
        pos = point["position"]
        enu = frame.from_geodetic(pos["latitude"], pos["longitude"], pos["altitude"])[0]
        for obs in point["observations"]:
            out.append((enu, recon["shots"][obs["shot_id"]], np.asarray(obs["projection"])))
    return out


def test_shots_are_upright_and_match_camera(recon: dict[str, Any]) -> None:
    cam, size = camera_of(recon)
    assert size == 3264.0
    assert (cam.width_px, cam.height_px) == (3264, 2448)
    for shot in recon["shots"].values():
        assert shot["orientation"] == 1  # EXIF orientation 1: no rotation of the image
        assert shot["camera"] in recon["cameras"]


def test_camera_model_reproduces_opensfm_perspective_formula(recon: dict[str, Any]) -> None:
    cam, size = camera_of(recon)
    (raw,) = recon["cameras"].values()
    pts = np.random.default_rng(0).uniform([-8, -6, 10], [8, 6, 40], (50, 3))
    xy = pts[:, :2] / pts[:, 2:]
    r2 = np.sum(xy**2, axis=1, keepdims=True)
    want = raw["focal"] * (1 + raw["k1"] * r2 + raw["k2"] * r2**2) * xy  # OpenSfM, normalized
    got = (cam.project(pts) - [cam.cx_px, cam.cy_px]) / size
    np.testing.assert_allclose(got, want, atol=1e-12)


def reprojection_px(recon: dict[str, Any], gcps: list[dict[str, Any]],
                    dz_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-observation error (px) with the GCPs raised by dz_m, and the camera-GCP range (m)."""
    cam, size = camera_of(recon)
    errors, ranges = [], []
    for enu, shot, observed in observations(recon, gcps):
        pose = cam_from_world(shot)
        x_cam = pose.apply(np.add(enu, (0.0, 0.0, dz_m)))
        predicted = (cam.project(x_cam)[0] - [cam.cx_px, cam.cy_px]) / size
        errors.append(np.linalg.norm(predicted - observed) * size)
        ranges.append(np.linalg.norm(x_cam))
    return np.array(errors), np.array(ranges)


def test_gcp_reprojection(recon: dict[str, Any], gcps: list[dict[str, Any]]) -> None:
    raw, _ = reprojection_px(recon, gcps, 0.0)
    assert len(raw) == 3
    fit = minimize_scalar(lambda dz: float(np.sum(reprojection_px(recon, gcps, dz)[0] ** 2)),
                          bounds=(-100.0, 100.0), method="bounded")
    dz = float(fit.x)
    errors, ranges = reprojection_px(recon, gcps, dz)
    print(f"raw px: {np.round(raw, 1)}; vertical offset {dz:.2f} m; corrected px: "
          f"{np.round(errors, 1)} median {np.median(errors):.1f} max {errors.max():.1f}")
    # Heights above ground vs. above sea level: the offset is Berlin Mitte's elevation.
    assert 25.0 < dz < 45.0
    cam, _ = camera_of(recon)
    sigma_m = np.array([shot[GPS_SIGMA_KEY] for _, shot, _ in observations(recon, gcps)])
    tolerance_px = cam.fx_px * sigma_m / ranges
    assert np.all(errors < tolerance_px), (errors, tolerance_px)
    assert np.median(errors) < 150.0  # measured 101 px; a convention error gives >> 1000 px


def test_gcp_bearing_is_datum_free(recon: dict[str, Any], gcps: list[dict[str, Any]]) -> None:
    cam, size = camera_of(recon)
    for enu, shot, observed in observations(recon, gcps):
        world_from_cam = cam_from_world(shot).inverse()
        pixel = observed * size + [cam.cx_px, cam.cy_px]
        ray = world_from_cam.rotate(cam.ray(pixel[None]))[0]
        to_gcp = enu - world_from_cam.translation
        miss = np.angle(np.exp(1j * (np.arctan2(ray[1], ray[0])
                                     - np.arctan2(to_gcp[1], to_gcp[0]))))
        tolerance = np.arctan(shot[GPS_SIGMA_KEY] / np.hypot(to_gcp[0], to_gcp[1]))
        assert abs(miss) < tolerance, (np.degrees(miss), np.degrees(tolerance))


def test_two_view_rays_meet(recon: dict[str, Any], gcps: list[dict[str, Any]]) -> None:
    cam, size = camera_of(recon)
    checked = 0
    for point in gcps:
        if len(point["observations"]) < 2:
            continue
        rays = []
        for obs in point["observations"][:2]:
            world_from_cam = cam_from_world(recon["shots"][obs["shot_id"]]).inverse()
            pixel = np.asarray(obs["projection"]) * size + [cam.cx_px, cam.cy_px]
            rays.append((world_from_cam.translation,
                         world_from_cam.rotate(cam.ray(pixel[None]))[0]))
        (c1, v1), (c2, v2) = rays
        # Closest approach of the two rays, as an angle at the nearer camera, in px.
        a = np.array([[v1 @ v1, -v1 @ v2], [v1 @ v2, -v2 @ v2]])
        t1, t2 = np.linalg.solve(a, [(c2 - c1) @ v1, (c2 - c1) @ v2])
        assert t1 > 0 and t2 > 0  # the GCP is in front of both cameras
        gap_m = np.linalg.norm((c1 + t1 * v1) - (c2 + t2 * v2))
        gap_px = gap_m / min(t1, t2) * cam.fx_px
        assert gap_px < 10.0, gap_px  # measured 6.0 px (GCP 0) and 1.5 px (GCP 1)
        checked += 1
    assert checked == 2
