"""WGS-84 geodesy, checked against pymap3d (an independent implementation)."""

import numpy as np
import pymap3d
import pytest

from estimators.gnss import geodesy as geo


def test_reference_points():
    np.testing.assert_allclose(geo.geodetic_to_ecef(0.0, 0.0, 0.0), [geo.WGS84_A_M, 0, 0])
    np.testing.assert_allclose(geo.geodetic_to_ecef(np.pi / 2, 0.0, 0.0), [0, 0, geo.WGS84_B_M],
                               atol=1e-9)
    lat, lon, h = geo.ecef_to_geodetic(np.array([0.0, 0.0, -geo.WGS84_B_M - 10.0]))
    assert lat == pytest.approx(-np.pi / 2) and h == pytest.approx(10.0, abs=1e-6)


def test_round_trip_surface_to_orbit():
    rng = np.random.default_rng(0)
    lat = rng.uniform(-np.pi / 2, np.pi / 2, 5000)
    lon = rng.uniform(-np.pi, np.pi, 5000)
    h = rng.uniform(-1000.0, 2.6e7, 5000)
    xyz = geo.geodetic_to_ecef(lat, lon, h)
    lat2, lon2, h2 = geo.ecef_to_geodetic(xyz)
    np.testing.assert_allclose(lat2, lat, atol=1e-11)
    np.testing.assert_allclose(np.angle(np.exp(1j * (lon2 - lon))), 0.0, atol=1e-11)
    np.testing.assert_allclose(h2, h, atol=1e-5)


def test_against_pymap3d():
    rng = np.random.default_rng(1)
    for _ in range(20):
        lat, lon, h = rng.uniform(-80, 80), rng.uniform(-180, 180), rng.uniform(-100, 5000)
        ref = np.array(pymap3d.geodetic2ecef(lat, lon, h))
        np.testing.assert_allclose(geo.geodetic_to_ecef(np.radians(lat), np.radians(lon), h),
                                   ref, atol=1e-6)
        sat = ref + rng.normal(0, 1.5e7, 3)
        e, n, u = pymap3d.ecef2enu(*sat, lat, lon, h)
        np.testing.assert_allclose(geo.ecef_to_enu(sat, ref), [e, n, u], atol=1e-4)
        az, el, _ = pymap3d.ecef2aer(*sat, lat, lon, h)
        el_r, az_r = geo.elevation_azimuth(sat, ref)
        assert np.degrees(el_r) == pytest.approx(el, abs=1e-8)
        assert np.degrees(az_r) == pytest.approx(az % 360, abs=1e-8)


def test_frames_orthonormal_and_consistent():
    lat, lon = np.radians(43.56), np.radians(1.48)
    r = geo.rot_ecef_to_enu(lat, lon)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(r) == pytest.approx(1.0)
    ref = geo.geodetic_to_ecef(lat, lon, 150.0)
    p = ref + np.array([100.0, -50.0, 20.0])
    ned = geo.ecef_to_ned(p, ref)
    enu = geo.ecef_to_enu(p, ref)
    np.testing.assert_allclose(ned, [enu[1], enu[0], -enu[2]])
    np.testing.assert_allclose(geo.ned_to_ecef(ned, ref), p, atol=1e-8)
    np.testing.assert_allclose(geo.enu_to_ecef(enu, ref), p, atol=1e-8)
    # a point straight up is at 90 deg elevation; one to the north-east at 45 deg azimuth
    up = geo.enu_to_ecef([0.0, 0.0, 2e7], ref)
    assert np.degrees(geo.elevation_azimuth(up, ref)[0]) == pytest.approx(90.0)
    ne = geo.enu_to_ecef([1000.0, 1000.0, 0.0], ref)
    assert np.degrees(geo.elevation_azimuth(ne, ref)[1]) == pytest.approx(45.0)



def test_rotation_broadcasts():
    """ECEF->ENU matrices broadcast latitude against longitude; each equals the scalar one."""
    lon = np.linspace(-3.0, 3.0, 5)
    rot = geo.rot_ecef_to_enu(0.3, lon)
    assert rot.shape == (5, 3, 3) and geo.rot_ecef_to_enu(0.3, 1.0).shape == (3, 3)
    np.testing.assert_array_equal(rot[2], geo.rot_ecef_to_enu(0.3, lon[2]))
    lat = np.linspace(-1.5, 1.5, 4)[:, None]
    grid = geo.rot_ecef_to_enu(lat, lon)
    assert grid.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(grid @ np.swapaxes(grid, -1, -2), np.broadcast_to(np.eye(3),
                                                                                 grid.shape),
                               atol=1e-15)
    np.testing.assert_array_equal(grid[1, 3], geo.rot_ecef_to_enu(lat[1, 0], lon[3]))
