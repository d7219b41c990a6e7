"""Satellite Doppler prediction and its uncertainty under assistance errors (thesis §5.2).

Convention (as gnss-sdr and DESIGN.md): Doppler is **positive when the received carrier is above
nominal**, i.e. for an approaching satellite: ``doppler_hz = -(f/c) * d(range)/dt``.

The assistance budget of thesis Fig. 5.3-5.6 and 5.10: the satellite Doppler (and elevation /
azimuth) predicted for a user whose position is known to ±15 km (GSM cell) and time to ±2 s,
compared with the prediction at the true position and time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimators.gnss.ephemeris import GpsEphemeris
from estimators.gnss.geodesy import (
    ecef_to_geodetic,
    elevation_azimuth,
    geodetic_to_ecef,
    los_unit_ecef,
    rot_ecef_to_enu,
)
from estimators.gnss.orbit import (
    GpsAlmanac,
    as_table,
    satellite_state_at_reception,
    select_index_table,
)
from estimators.gnss.time import C_MPS, F_L1_HZ


def doppler_from_state(sat_pos_ecef_m, sat_vel_ecef_mps, user_pos_ecef_m, user_vel_ecef_mps=0.0,
                       freq_hz=F_L1_HZ, sat_clock_drift_sps=0.0):
    """Doppler (Hz, + = approaching) of a carrier ``freq_hz`` from ECEF states (same frame).

    ``-(f/c) * u.(v_sat - v_user) + f * sat_clock_drift`` with u the unit vector user->satellite.
    Receiver clock drift is not included (it adds ``-f * rx_drift``).
    """
    u, _ = los_unit_ecef(sat_pos_ecef_m, user_pos_ecef_m)
    rel = np.asarray(sat_vel_ecef_mps, dtype=np.float64) - np.asarray(user_vel_ecef_mps)
    range_rate = np.sum(u * rel, axis=-1)
    return -freq_hz / C_MPS * range_rate + freq_hz * np.asarray(sat_clock_drift_sps)


def _as_ephemerides(orbits):
    """Almanacs become harmonics-free ephemerides (same Kepler code)."""
    return [o.as_ephemeris() if isinstance(o, GpsAlmanac) else o for o in orbits]


def predict_doppler(orbits, week, tow_s, user_pos_ecef_m, user_vel_ecef_mps=0.0,
                    freq_hz=F_L1_HZ, include_sat_clock: bool = True):
    """(doppler_hz, el_rad, az_rad) for each orbit at receive time (week, tow_s).

    ``orbits``: GpsEphemeris / GpsAlmanac items (one per satellite) or an EphemerisTable, each
    broadcast against ``tow_s`` and ``user_pos_ecef_m`` (..., 3). Light time and Earth rotation
    are included (:func:`satellite_state_at_reception`).
    """
    if isinstance(orbits, GpsEphemeris | GpsAlmanac):
        orbits = [orbits]
    table = orbits if not isinstance(orbits, list | tuple) else as_table(_as_ephemerides(orbits))
    geo = satellite_state_at_reception(table, week, tow_s, user_pos_ecef_m)
    st = geo.state
    drift = st.clock_drift_sps if include_sat_clock else 0.0
    dop = doppler_from_state(st.pos_ecef_m, st.vel_ecef_mps, user_pos_ecef_m, user_vel_ecef_mps,
                             freq_hz, drift)
    el, az = elevation_azimuth(st.pos_ecef_m, user_pos_ecef_m)
    return dop, el, az


@dataclass
class DopplerUncertainty:
    """Assistance-error study, arrays (times, satellites). Errors are max |prediction - truth|.

    ``err_time_hz``: time off by ±time_error_s; ``err_pos_hz``: position off by pos_error_m in
    any horizontal direction; ``err_both_hz``: both at once; ``err_el_deg``/``err_az_deg``: angle
    errors for the combined case (azimuth error wrapped to ±180).
    """

    tow_s: np.ndarray
    prn: np.ndarray
    doppler_hz: np.ndarray
    el_deg: np.ndarray
    az_deg: np.ndarray
    err_time_hz: np.ndarray
    err_pos_hz: np.ndarray
    err_both_hz: np.ndarray
    err_el_deg: np.ndarray
    err_az_deg: np.ndarray
    pos_error_m: float
    time_error_s: float

    def visible(self, mask_deg: float = 0.0) -> np.ndarray:
        return self.el_deg > mask_deg

    def summary(self, mask_deg: float = 0.0) -> dict:
        """Maxima over visible satellites (the numbers the thesis quotes)."""
        v = self.visible(mask_deg)

        def mx(a):
            return float(np.max(a[v])) if np.any(v) else float("nan")

        return {
            "max_err_time_hz": mx(self.err_time_hz),
            "max_err_pos_hz": mx(self.err_pos_hz),
            "max_err_both_hz": mx(self.err_both_hz),
            "max_err_el_deg": mx(self.err_el_deg),
            "max_err_az_deg": mx(np.abs(self.err_az_deg)),
            "max_abs_doppler_hz": mx(np.abs(self.doppler_hz)),
        }


def doppler_uncertainty(orbits, week, tow_s, user_pos_ecef_m, pos_error_m: float = 15e3,
                        time_error_s: float = 2.0, n_directions: int = 16,
                        freq_hz: float = F_L1_HZ) -> DopplerUncertainty:
    """Satellite Doppler prediction error for assistance errors (thesis Fig. 5.3-5.6, 5.10).

    ``orbits``: GpsAlmanac or GpsEphemeris items; with several per PRN, the one with the closest
    reference time is used at each epoch regardless of its fit interval (a whole-day study, as
    the thesis did with almanacs). ``tow_s`` (T,) is a grid of GPS times of week of ``week``.
    The static user sits at ``user_pos_ecef_m``; errors are taken at ``n_directions`` points of
    the horizontal circle of radius ``pos_error_m`` (Doppler is ~linear in position at 15 km, so
    the circle bounds the disc) and at t ± ``time_error_s``.
    """
    ephs = _as_ephemerides(orbits)
    tow = np.atleast_1d(np.asarray(tow_s, dtype=np.float64))
    prns = np.array(sorted({e.prn for e in ephs}))
    idx = select_index_table(ephs, prns, week, tow, max_age_s=np.inf)
    table = as_table(ephs).take(np.maximum(idx, 0))  # (T, P)
    user = np.asarray(user_pos_ecef_m, dtype=np.float64)
    lat, lon, h = ecef_to_geodetic(user)
    enu_to_ecef_rot = rot_ecef_to_enu(lat, lon).T
    ang = 2.0 * np.pi * np.arange(n_directions) / n_directions
    offsets_enu = np.stack([np.sin(ang), np.cos(ang), np.zeros_like(ang)], -1) * pos_error_m
    # keep the offset points at the user's height above the ellipsoid
    pts = user + offsets_enu @ enu_to_ecef_rot.T
    plat, plon, _ = ecef_to_geodetic(pts)
    pts = geodetic_to_ecef(plat, plon, np.full_like(plat, h))

    tt = tow[:, None]
    d0, el0, az0 = predict_doppler(table, week, tt, user, freq_hz=freq_hz)
    err_time = np.zeros_like(d0)
    for s in (-time_error_s, time_error_s):
        d, _, _ = predict_doppler(table, week, tt + s, user, freq_hz=freq_hz)
        err_time = np.maximum(err_time, np.abs(d - d0))
    err_pos = np.zeros_like(d0)
    err_both = np.zeros_like(d0)
    err_el = np.zeros_like(d0)
    err_az = np.zeros_like(d0)
    for p in pts:
        d, _, _ = predict_doppler(table, week, tt, p, freq_hz=freq_hz)
        err_pos = np.maximum(err_pos, np.abs(d - d0))
        for s in (-time_error_s, time_error_s):
            d, el, az = predict_doppler(table, week, tt + s, p, freq_hz=freq_hz)
            err_both = np.maximum(err_both, np.abs(d - d0))
            err_el = np.maximum(err_el, np.abs(np.degrees(el - el0)))
            daz = np.degrees(np.angle(np.exp(1j * (az - az0))))
            err_az = np.where(np.abs(daz) > np.abs(err_az), daz, err_az)
    invalid = idx < 0
    for a in (d0, err_time, err_pos, err_both, err_el, err_az):
        a[invalid] = np.nan
    el_deg = np.where(invalid, np.nan, np.degrees(el0))
    return DopplerUncertainty(tow, prns, d0, el_deg, np.degrees(az0), err_time, err_pos,
                              err_both, err_el, err_az, float(pos_error_m), float(time_error_s))
