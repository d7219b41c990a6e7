"""WGS-84 Earth model: constants, Somigliana normal gravity, radii of curvature, local NED.

Shared by the simulator and the INS mechanisation (THESIS_NOTES §2.4: position from velocity
through the radii of curvature, gravity from the Somigliana model).

Local navigation positions ``pos_ned_m`` are *curvilinear* NED coordinates about an origin
``(lat0, lon0, h0)``: north = arc length along the meridian, east = arc length along the parallel,
down = ``h0 − h``. The NED axes at a point are therefore the local-level axes of that point, which
is what a local-level INS mechanisation integrates (:func:`ned_to_geodetic`).
"""

from __future__ import annotations

import numpy as np

from estimators.gnss.geodesy import WGS84_A_M, WGS84_B_M, WGS84_E2, WGS84_F  # noqa: F401 - one set

WGS84_GM_M3PS2 = 3.986004418e14
"""Geocentric gravitational constant (m³/s²)."""
EARTH_RATE_RADPS = 7.292115e-5
"""Earth rotation rate ω_ie (rad/s)."""
GAMMA_EQUATOR_MPS2 = 9.7803253359
"""Normal gravity at the equator (m/s²)."""
GAMMA_POLE_MPS2 = 9.8321849378
"""Normal gravity at the poles (m/s²)."""
G0_MPS2 = 9.80665
"""Standard gravity g0 (m/s²), used for unit conversions (1 g)."""

_SOMIGLIANA_K = (WGS84_B_M * GAMMA_POLE_MPS2) / (WGS84_A_M * GAMMA_EQUATOR_MPS2) - 1.0
_M_RATIO = EARTH_RATE_RADPS**2 * WGS84_A_M**2 * WGS84_B_M / WGS84_GM_M3PS2


def normal_gravity_mps2(lat_rad, height_m=0.0):
    """Somigliana normal gravity magnitude (m/s²) at geodetic latitude and ellipsoidal height.

    Closed Somigliana formula on the ellipsoid with the second-order free-air height
    correction (NIMA TR8350.2 eq. 4-1 and 4-3). Includes the centrifugal part (plumb-line gravity),
    so the specific force at rest on the Earth is ``−gravity`` along the local down axis.
    """
    lat = np.asarray(lat_rad, dtype=float)
    h = np.asarray(height_m, dtype=float)
    s2 = np.sin(lat) ** 2
    gamma0 = GAMMA_EQUATOR_MPS2 * (1.0 + _SOMIGLIANA_K * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
    corr = (
        1.0
        - 2.0 / WGS84_A_M * (1.0 + WGS84_F + _M_RATIO - 2.0 * WGS84_F * s2) * h
        + 3.0 * h**2 / WGS84_A_M**2
    )
    return gamma0 * corr


def gravity_ned_mps2(lat_rad, height_m=0.0) -> np.ndarray:
    """Normal gravity vector (..., 3) in NED (m/s²): ``[0, 0, γ(lat, h)]`` (the deflection of the
    vertical is neglected)."""
    g = np.asarray(normal_gravity_mps2(lat_rad, height_m))
    out = np.zeros(g.shape + (3,))
    out[..., 2] = g
    return out


def radii_of_curvature_m(lat_rad):
    """Meridian radius ``R_M`` and transverse (prime-vertical) radius ``R_N`` in metres.

    ``R_M = a(1−e²)/(1−e² sin²φ)^{3/2}``, ``R_N = a/sqrt(1−e² sin²φ)``; the thesis calls them
    ``R_λ`` and ``R_Φ`` (§3.4).
    """
    s2 = np.sin(np.asarray(lat_rad, dtype=float)) ** 2
    w = np.sqrt(1.0 - WGS84_E2 * s2)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3, WGS84_A_M / w


def earth_rate_ned_radps(lat_rad) -> np.ndarray:
    """Earth rotation ω_ie expressed in NED (..., 3), rad/s: ``Ω[cos φ, 0, −sin φ]``."""
    lat = np.asarray(lat_rad, dtype=float)
    out = np.zeros(lat.shape + (3,))
    out[..., 0] = EARTH_RATE_RADPS * np.cos(lat)
    out[..., 2] = -EARTH_RATE_RADPS * np.sin(lat)
    return out


def transport_rate_ned_radps(lat_rad, height_m, vel_ned_mps) -> np.ndarray:
    """Transport rate ω_en in NED (..., 3), rad/s, of a local-level frame moving at ``vel_ned``:
    ``[v_E/(R_N+h), −v_N/(R_M+h), −v_E tan φ/(R_N+h)]``."""
    lat = np.asarray(lat_rad, dtype=float)
    h = np.asarray(height_m, dtype=float)
    v = np.asarray(vel_ned_mps, dtype=float)
    r_m, r_n = radii_of_curvature_m(lat)
    out = np.empty(np.broadcast_shapes(lat.shape, h.shape, v.shape[:-1]) + (3,))
    out[..., 0] = v[..., 1] / (r_n + h)
    out[..., 1] = -v[..., 0] / (r_m + h)
    out[..., 2] = -v[..., 1] * np.tan(lat) / (r_n + h)
    return out


def ned_to_geodetic(pos_ned_m, lat0_rad: float, lon0_rad: float, h0_m: float):
    """Geodetic latitude (rad), longitude (rad) and height (m) of curvilinear NED positions.

    ``h = h0 − D``; ``lat = lat0 + N/(R_M + h)``, ``lon = lon0 + E/((R_N + h)·cos lat)`` with the
    radii evaluated at the mid latitude (second-order accurate: < 1 mm over 10 km).
    """
    p = np.asarray(pos_ned_m, dtype=float)
    h = h0_m - p[..., 2]
    r_m0, _ = radii_of_curvature_m(lat0_rad)
    lat_approx = lat0_rad + p[..., 0] / (r_m0 + h)
    lat_mid = 0.5 * (lat0_rad + lat_approx)
    r_m, r_n = radii_of_curvature_m(lat_mid)
    lat = lat0_rad + p[..., 0] / (r_m + h)
    lat_mid = 0.5 * (lat0_rad + lat)
    r_m, r_n = radii_of_curvature_m(lat_mid)
    lat = lat0_rad + p[..., 0] / (r_m + h)
    lon = lon0_rad + p[..., 1] / ((r_n + h) * np.cos(0.5 * (lat0_rad + lat)))
    return lat, lon, h


def geodetic_to_ned(lat_rad, lon_rad, height_m, lat0_rad: float, lon0_rad: float, h0_m: float):
    """Inverse of :func:`ned_to_geodetic`: curvilinear NED (..., 3) in metres."""
    lat = np.asarray(lat_rad, dtype=float)
    lon = np.asarray(lon_rad, dtype=float)
    h = np.asarray(height_m, dtype=float)
    lat_mid = 0.5 * (lat0_rad + lat)
    r_m, r_n = radii_of_curvature_m(lat_mid)
    north = (lat - lat0_rad) * (r_m + h)
    east = (lon - lon0_rad) * (r_n + h) * np.cos(lat_mid)
    return np.stack(np.broadcast_arrays(north, east, h0_m - h), axis=-1)
