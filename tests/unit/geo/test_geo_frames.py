"""pgg.geo.frames against hand-coded WGS84 formulas and pyproj."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import Transformer

from pgg.errors import InvalidInput
from pgg.geo import EnuFrame, ecef_to_geodetic, geodetic_to_ecef

A = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)


def hand_ecef(lat_deg: float, lon_deg: float, h: float) -> np.ndarray:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    return np.array([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - E2) + h) * np.sin(lat)])


def hand_enu(lat0: float, lon0: float, h0: float, ecef: np.ndarray) -> np.ndarray:
    la, lo = np.radians(lat0), np.radians(lon0)
    r = np.array([[-np.sin(lo), np.cos(lo), 0.0],
                  [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                  [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]])
    return r @ (ecef - hand_ecef(lat0, lon0, h0))


GEODETIC = [
    (0.0, 0.0, 0.0),
    (90.0, 0.0, 0.0),
    (-90.0, 45.0, 100.0),
    (47.1410, 9.5209, 455.0),
    (52.51896, 13.40038, 34.0),
    (-33.8688, 151.2093, -20.0),
    (10.0, -179.9, 8848.0),
]


@pytest.mark.parametrize(("lat", "lon", "h"), GEODETIC)
def test_geodetic_to_ecef_matches_wgs84_formulas(lat: float, lon: float, h: float) -> None:
    got = geodetic_to_ecef(lat, lon, h)[0]
    np.testing.assert_allclose(got, hand_ecef(lat, lon, h), atol=1e-6)


def test_ecef_poles_and_equator_hand_values() -> None:
    b = A * (1.0 - F)
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 0.0, 0.0)[0], [A, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 90.0, 10.0)[0], [0.0, A + 10, 0.0],
                               atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(90.0, 0.0, 0.0)[0], [0.0, 0.0, b], atol=1e-6)


def test_ecef_round_trip_vectorized() -> None:
    lat, lon, h = np.array(GEODETIC).T
    back = ecef_to_geodetic(geodetic_to_ecef(lat, lon, h))
    np.testing.assert_allclose(back[:, 2], h, atol=1e-6)
    np.testing.assert_allclose(back[:, 0], lat, atol=1e-9)
    not_pole = np.abs(lat) < 90.0
    np.testing.assert_allclose(back[not_pole, 1], lon[not_pole], atol=1e-9)


ORIGINS = [(47.1410, 9.5209, 455.0), (52.51896, 13.40038, 0.0), (-33.87, 151.21, 30.0)]


@pytest.mark.parametrize(("lat0", "lon0", "h0"), ORIGINS)
def test_enu_matches_hand_rotation_and_round_trips(lat0: float, lon0: float, h0: float) -> None:
    frame = EnuFrame(lat0, lon0, h0)
    rng = np.random.default_rng(1)
    lat = lat0 + rng.uniform(-0.02, 0.02, 50)
    lon = lon0 + rng.uniform(-0.02, 0.02, 50)
    h = h0 + rng.uniform(-50, 300, 50)
    enu = frame.from_geodetic(lat, lon, h)
    want = np.array([hand_enu(lat0, lon0, h0, hand_ecef(a, b, c)) for a, b, c in zip(
        lat, lon, h, strict=True)])
    np.testing.assert_allclose(enu, want, atol=1e-6)
    back = frame.to_geodetic(enu)
    np.testing.assert_allclose(back[:, 0], lat, atol=1e-10)
    np.testing.assert_allclose(back[:, 1], lon, atol=1e-10)
    np.testing.assert_allclose(back[:, 2], h, atol=1e-6)
    ecef = frame.to_ecef(enu)
    np.testing.assert_allclose(frame.from_ecef(ecef), enu, atol=1e-6)


@pytest.mark.parametrize(("lat0", "lon0", "h0"), ORIGINS)
def test_enu_vs_pyproj_topocentric(lat0: float, lon0: float, h0: float) -> None:
    # Independent pyproj route: geodetic -> ECEF (CRS), then PROJ's topocentric on ECEF.
    to_ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    topo = Transformer.from_pipeline(
        f"+proj=topocentric +ellps=WGS84 +lat_0={lat0} +lon_0={lon0} +h_0={h0}")
    lat, lon, h = lat0 + 0.01, lon0 - 0.015, h0 + 42.0
    x, y, z = to_ecef.transform(lon, lat, h)
    want = np.array(topo.transform(x, y, z))
    got = EnuFrame(lat0, lon0, h0).from_geodetic(lat, lon, h)[0]
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_one_degree_north_is_about_111_km() -> None:
    enu = EnuFrame(0.0, 0.0).from_geodetic(1.0, 0.0, 0.0)[0]
    assert enu[1] == pytest.approx(110_574, abs=200)  # meridian arc length near the equator


@pytest.mark.parametrize(("lat", "lon", "h", "field"), [
    (91.0, 0.0, 0.0, "lat_deg"), (np.nan, 0.0, 0.0, "lat_deg"), (0.0, 181.0, 0.0, "lon_deg"),
    (0.0, np.inf, 0.0, "lon_deg"), (0.0, 0.0, 2e5, "alt_m"),
])
def test_bad_geodetic_names_field(lat: float, lon: float, h: float, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        geodetic_to_ecef(lat, lon, h)
    assert info.value.field == field
    with pytest.raises(InvalidInput) as info:
        EnuFrame(lat, lon, h)
    assert info.value.field == "origin." + field


def test_bad_enu_shape() -> None:
    with pytest.raises(InvalidInput) as info:
        EnuFrame(0.0, 0.0).to_ecef(np.zeros((3, 2)))
    assert info.value.field == "enu_m"
