"""WGS84 <-> ECEF <-> ENU (app.geo): known values, round trips, the ENU frame's axes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.geo import A, B, GeoOrigin, ecef_to_geodetic, enu_rotation, geodetic_to_ecef


@pytest.mark.parametrize(
    ("llh", "xyz"),
    [
        ((0.0, 0.0, 0.0), (A, 0.0, 0.0)),  # the equator on the prime meridian
        ((0.0, 90.0, 0.0), (0.0, A, 0.0)),
        ((90.0, 0.0, 0.0), (0.0, 0.0, B)),  # the north pole: the semi-minor axis
        ((-90.0, 0.0, 100.0), (0.0, 0.0, -B - 100.0)),
        # a published pair (a GNSS receiver test point in Arizona)
        ((33.03956, -114.336902, 3237.725), (-2206719.103843, -4878960.298373, 3459402.703715)),
    ],
)
def test_known_values(llh: tuple[float, float, float], xyz: tuple[float, float, float]) -> None:
    got = geodetic_to_ecef(*llh)
    # the published point is rounded to 1e-5 degrees: its ECEF is a few cm off ours
    tol = 0.1 if llh[0] == 33.03956 else 1e-6
    np.testing.assert_allclose(got, xyz, atol=tol)
    lat, lon, h = ecef_to_geodetic(np.array(xyz))
    assert lat == pytest.approx(llh[0], abs=1e-5)
    assert h == pytest.approx(llh[2], abs=1e-3)
    if abs(llh[0]) < 90:
        assert lon == pytest.approx(llh[1], abs=1e-5)


def test_round_trip_is_sub_millimetre_everywhere() -> None:
    rng = np.random.default_rng(0)
    for lat, lon, h in zip(
        rng.uniform(-89.9, 89.9, 500),
        rng.uniform(-180, 180, 500),
        rng.uniform(-500, 9000, 500),
        strict=True,
    ):
        back = ecef_to_geodetic(geodetic_to_ecef(lat, lon, h))
        # 1e-9 degrees of latitude are 0.1 mm on the ground
        assert back[0] == pytest.approx(lat, abs=1e-9)
        assert back[1] == pytest.approx(lon, abs=1e-9)
        assert back[2] == pytest.approx(h, abs=1e-4)


def test_enu_axes() -> None:
    origin = GeoOrigin(-27.4775, 153.0280, 30.0)  # Brisbane
    # a point north of the origin has a positive north coordinate and almost no east
    north = origin.to_enu(-27.4775 + 1e-4, 153.0280, 30.0)
    assert north[1] == pytest.approx(11.08, abs=0.05) and abs(north[0]) < 1e-6
    east = origin.to_enu(-27.4775, 153.0280 + 1e-4, 30.0)
    assert east[0] == pytest.approx(9.88, abs=0.05) and abs(east[1]) < 1e-3
    up = origin.to_enu(-27.4775, 153.0280, 40.0)
    np.testing.assert_allclose(up, [0, 0, 10.0], atol=1e-9)
    R = enu_rotation(origin.lat, origin.lon)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_enu_round_trip_within_a_millimetre() -> None:
    origin = GeoOrigin(48.1374, 11.5755, 519.0)
    rng = np.random.default_rng(1)
    for e, n, u in rng.uniform(-5000, 5000, (200, 3)):
        lat, lon, h = origin.to_geodetic(np.array([e, n, u]))
        np.testing.assert_allclose(origin.to_enu(lat, lon, h), [e, n, u], atol=1e-6)


def test_orientation_in_the_local_tangent_plane() -> None:
    origin = GeoOrigin(0.0, 0.0, 0.0)
    # at the origin the map frame is the local ENU frame
    R = np.eye(3)
    np.testing.assert_allclose(origin.enu_orientation(np.zeros(3), R), R, atol=1e-12)
    # 10 km east the tangent plane has turned by 10 km / 6378 km about the north axis
    turned = origin.enu_orientation(np.array([10000.0, 0.0, 0.0]), R)
    angle = math.degrees(math.acos((np.trace(turned) - 1.0) / 2.0))
    assert angle == pytest.approx(math.degrees(10000.0 / A), rel=1e-3)


def test_meta_and_parse() -> None:
    o = GeoOrigin.parse("-27.5, 153.0, 12")
    assert GeoOrigin.of({"geo_origin": o.to_meta()}) == o
    assert GeoOrigin.of({}) is None
    assert GeoOrigin.parse("1,2").alt == 0.0
    for bad in ("1", "a,b", "91,0", "0,181", "nan,0", "1,2,3,4"):
        with pytest.raises(ValueError):
            GeoOrigin.parse(bad)
