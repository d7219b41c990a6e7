"""WGS-84 geodesy: ECEF <-> geodetic, local ENU/NED frames, elevation/azimuth (numpy, vectorised).

All angles in radians, lengths in metres. Positions are ``(..., 3)`` arrays. Local frames
(NIMA TR8350.2, Misra & Enge §4.A): ENU = east, north, up; NED = north, east, down.
"""

from __future__ import annotations

import numpy as np

WGS84_A_M = 6_378_137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)  # semi-minor axis, m
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared


def geodetic_to_ecef(lat_rad, lon_rad, height_m):
    """ECEF position (..., 3) m from geodetic latitude, longitude (rad), ellipsoidal height (m)."""
    lat = np.asarray(lat_rad, dtype=np.float64)
    lon = np.asarray(lon_rad, dtype=np.float64)
    h = np.asarray(height_m, dtype=np.float64)
    sin_lat = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * sin_lat
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(pos_ecef_m):
    """(lat_rad, lon_rad, height_m) of ECEF positions (..., 3) in m.

    Bowring's parametric-latitude start followed by two Newton-type refinements: better than
    1e-6 m from the Earth's surface to GNSS orbit altitudes.
    """
    pos = np.asarray(pos_ecef_m, dtype=np.float64)
    x, y, z = pos[..., 0], pos[..., 1], pos[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z * WGS84_A_M, p * WGS84_B_M)
    lat = np.arctan2(
        z + WGS84_EP2 * WGS84_B_M * np.sin(beta) ** 3,
        p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3,
    )
    for _ in range(2):
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
        lat = np.arctan2(
            z + WGS84_EP2 * WGS84_B_M * np.sin(beta) ** 3,
            p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3,
        )
    sin_lat = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    cos_lat = np.cos(lat)
    # height formula well conditioned at all latitudes
    h = p * cos_lat + z * sin_lat - n * (1.0 - WGS84_E2 * sin_lat**2)
    return lat, lon, h


def rot_ecef_to_enu(lat_rad, lon_rad):
    """Rotation matrices (..., 3, 3) taking ECEF vectors to local east-north-up."""
    lat = np.asarray(lat_rad, dtype=np.float64)
    lon = np.asarray(lon_rad, dtype=np.float64)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    rot = np.empty(np.broadcast_shapes(lat.shape, lon.shape) + (3, 3))
    rot[..., 0, 0] = -so
    rot[..., 0, 1] = co
    rot[..., 0, 2] = 0.0
    rot[..., 1, 0] = -sl * co
    rot[..., 1, 1] = -sl * so
    rot[..., 1, 2] = cl
    rot[..., 2, 0] = cl * co
    rot[..., 2, 1] = cl * so
    rot[..., 2, 2] = sl
    return rot


def rot_ecef_to_ned(lat_rad, lon_rad):
    """Rotation matrices (..., 3, 3) taking ECEF vectors to local north-east-down."""
    enu = rot_ecef_to_enu(lat_rad, lon_rad)
    return np.stack([enu[..., 1, :], enu[..., 0, :], -enu[..., 2, :]], axis=-2)


def ecef_to_enu(pos_ecef_m, ref_ecef_m):
    """ENU coordinates (..., 3) in m of ECEF points relative to the ECEF reference point."""
    ref = np.asarray(ref_ecef_m, dtype=np.float64)
    lat, lon, _ = ecef_to_geodetic(ref)
    rot = rot_ecef_to_enu(lat, lon)
    d = np.asarray(pos_ecef_m, dtype=np.float64) - ref
    return np.einsum("...ij,...j->...i", rot, d)


def enu_to_ecef(pos_enu_m, ref_ecef_m):
    """ECEF points (..., 3) in m from ENU coordinates relative to the ECEF reference point."""
    ref = np.asarray(ref_ecef_m, dtype=np.float64)
    lat, lon, _ = ecef_to_geodetic(ref)
    rot = rot_ecef_to_enu(lat, lon)
    return ref + np.einsum("...ji,...j->...i", rot, np.asarray(pos_enu_m, dtype=np.float64))


def ecef_to_ned(pos_ecef_m, ref_ecef_m):
    """NED coordinates (..., 3) in m of ECEF points relative to the ECEF reference point."""
    enu = ecef_to_enu(pos_ecef_m, ref_ecef_m)
    return np.stack([enu[..., 1], enu[..., 0], -enu[..., 2]], axis=-1)


def ned_to_ecef(pos_ned_m, ref_ecef_m):
    """ECEF points (..., 3) in m from NED coordinates relative to the ECEF reference point."""
    ned = np.asarray(pos_ned_m, dtype=np.float64)
    enu = np.stack([ned[..., 1], ned[..., 0], -ned[..., 2]], axis=-1)
    return enu_to_ecef(enu, ref_ecef_m)


def los_unit_ecef(sat_ecef_m, user_ecef_m):
    """(unit line-of-sight vectors user->satellite (..., 3), geometric ranges (...,) in m)."""
    d = np.asarray(sat_ecef_m, dtype=np.float64) - np.asarray(user_ecef_m, dtype=np.float64)
    rng = np.linalg.norm(d, axis=-1)
    return d / rng[..., None], rng


def elevation_azimuth(sat_ecef_m, user_ecef_m):
    """(elevation_rad, azimuth_rad) of satellites seen from user positions (broadcasting).

    Elevation above the local ellipsoidal horizon; azimuth from north, clockwise, in [0, 2*pi).
    """
    user = np.asarray(user_ecef_m, dtype=np.float64)
    lat, lon, _ = ecef_to_geodetic(user)
    rot = rot_ecef_to_enu(lat, lon)
    u, _ = los_unit_ecef(sat_ecef_m, user)
    enu = np.einsum("...ij,...j->...i", rot, u)
    el = np.arcsin(np.clip(enu[..., 2], -1.0, 1.0))
    az = np.mod(np.arctan2(enu[..., 0], enu[..., 1]), 2.0 * np.pi)
    return el, az
