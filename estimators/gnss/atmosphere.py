"""Atmospheric delays: Klobuchar ionosphere and Saastamoinen troposphere with Niell mapping.

Thesis §2.1.4 (THESIS_NOTES §1.3): Klobuchar removes ~50 % of the ionospheric delay; the
troposphere delays 2.3 m at zenith to ~25 m near the horizon. All angles in radians; delays in
metres (or seconds where the name says ``_s``); ``tow_s`` is GPS time of week.
"""

from __future__ import annotations

import numpy as np

from estimators.gnss.time import C_MPS, F_L1_HZ

_SEMI = 1.0 / np.pi  # radians -> semicircles


def klobuchar_delay_s(lat_rad, lon_rad, el_rad, az_rad, tow_s, alpha, beta):
    """L1 ionospheric group delay (s) of the GPS broadcast model, IS-GPS-200 §20.3.3.5.2.5.

    ``alpha`` (4,) in s, s/sc, s/sc^2, s/sc^3 and ``beta`` (4,) in s, s/sc, ... as broadcast
    (RINEX ION ALPHA/BETA). Vectorised over the geometry and time arguments.
    """
    alpha = np.asarray(alpha, dtype=np.float64)
    beta = np.asarray(beta, dtype=np.float64)
    el = np.asarray(el_rad, dtype=np.float64) * _SEMI
    lat = np.asarray(lat_rad, dtype=np.float64) * _SEMI
    lon = np.asarray(lon_rad, dtype=np.float64) * _SEMI
    az = np.asarray(az_rad, dtype=np.float64)
    psi = 0.0137 / (el + 0.11) - 0.022  # Earth-centred angle, semicircles
    phi_i = np.clip(lat + psi * np.cos(az), -0.416, 0.416)  # pierce-point latitude
    lam_i = lon + psi * np.sin(az) / np.cos(phi_i * np.pi)
    phi_m = phi_i + 0.064 * np.cos((lam_i - 1.617) * np.pi)  # geomagnetic latitude
    t = np.mod(4.32e4 * lam_i + np.asarray(tow_s, dtype=np.float64), 86400.0)  # local time, s
    slant = 1.0 + 16.0 * (0.53 - el) ** 3  # obliquity factor
    amp = alpha[0] + phi_m * (alpha[1] + phi_m * (alpha[2] + phi_m * alpha[3]))
    amp = np.maximum(amp, 0.0)
    per = beta[0] + phi_m * (beta[1] + phi_m * (beta[2] + phi_m * beta[3]))
    per = np.maximum(per, 72000.0)
    x = 2.0 * np.pi * (t - 50400.0) / per
    day = 5.0e-9 + amp * (1.0 - x**2 / 2.0 + x**4 / 24.0)
    return slant * np.where(np.abs(x) < 1.57, day, 5.0e-9)


def klobuchar_delay_m(lat_rad, lon_rad, el_rad, az_rad, tow_s, alpha, beta, freq_hz=F_L1_HZ):
    """Ionospheric group delay (m) on a carrier ``freq_hz``: L1 value scaled by (f_L1/f)^2."""
    scale = (F_L1_HZ / np.asarray(freq_hz, dtype=np.float64)) ** 2
    return C_MPS * scale * klobuchar_delay_s(lat_rad, lon_rad, el_rad, az_rad, tow_s, alpha, beta)


# --- troposphere -------------------------------------------------------------------------------

def standard_atmosphere(height_m, relative_humidity=0.5):
    """(pressure_hpa, temperature_k, water_vapour_pressure_hpa) of the standard atmosphere
    at ellipsoidal/orthometric height ``height_m`` (as RTKLIB's ``tropmodel``)."""
    h = np.clip(np.asarray(height_m, dtype=np.float64), 0.0, 4.4e4)  # model valid below 44 km
    pres = 1013.25 * (1.0 - 2.2557e-5 * h) ** 5.2568
    temp = 15.0 - 6.5e-3 * h + 273.15
    e = 6.108 * relative_humidity * np.exp((17.15 * temp - 4684.0) / (temp - 38.45))
    return pres, temp, e


def saastamoinen_zenith_m(lat_rad, height_m, relative_humidity=0.5):
    """(hydrostatic, wet) zenith tropospheric delays in m (Saastamoinen 1972 with Davis et al.
    1985 gravity term) from the standard atmosphere at the site."""
    h = np.asarray(height_m, dtype=np.float64)
    pres, temp, e = standard_atmosphere(h, relative_humidity)
    lat = np.asarray(lat_rad, dtype=np.float64)
    zhd = 0.0022768 * pres / (1.0 - 0.00266 * np.cos(2.0 * lat) - 0.00028 * np.maximum(h, 0) / 1e3)
    zwd = 0.002277 * (1255.0 / temp + 0.05) * e
    return zhd, zwd


_NMF_LAT_DEG = np.array([15.0, 30.0, 45.0, 60.0, 75.0])
_NMF_HYD_AVG = np.array([
    [1.2769934e-3, 1.2683230e-3, 1.2465397e-3, 1.2196049e-3, 1.2045996e-3],
    [2.9153695e-3, 2.9152299e-3, 2.9288445e-3, 2.9022565e-3, 2.9024912e-3],
    [62.610505e-3, 62.837393e-3, 63.721774e-3, 63.824265e-3, 64.258455e-3],
])
_NMF_HYD_AMP = np.array([
    [0.0, 1.2709626e-5, 2.6523662e-5, 3.4000452e-5, 4.1202191e-5],
    [0.0, 2.1414979e-5, 3.0160779e-5, 7.2562722e-5, 11.723375e-5],
    [0.0, 9.0128400e-5, 4.3497037e-5, 84.795348e-5, 170.37206e-5],
])
_NMF_WET = np.array([
    [5.8021897e-4, 5.6794847e-4, 5.8118019e-4, 5.9727542e-4, 6.1641693e-4],
    [1.4275268e-3, 1.5138625e-3, 1.4572752e-3, 1.5007428e-3, 1.7599082e-3],
    [4.3472961e-2, 4.6729510e-2, 4.3908931e-2, 4.4626982e-2, 5.4736038e-2],
])
_NMF_HT = (2.53e-5, 5.49e-3, 1.14e-3)


def _marini(sin_el, a, b, c):
    return (1.0 + a / (1.0 + b / (1.0 + c))) / (sin_el + a / (sin_el + b / (sin_el + c)))


def _interp_lat(table, abs_lat_deg):
    return np.stack([np.interp(abs_lat_deg, _NMF_LAT_DEG, row) for row in table])


def niell_mapping(el_rad, lat_rad, height_m, day_of_year=None):
    """(hydrostatic, wet) Niell (1996) mapping functions; ``day_of_year`` None = annual mean.

    Elevations are clipped at 1 deg below which the model is not defined.
    """
    el = np.maximum(np.asarray(el_rad, dtype=np.float64), np.radians(1.0))
    lat = np.asarray(lat_rad, dtype=np.float64)
    abs_lat = np.abs(np.degrees(lat))
    sin_el = np.sin(el)
    avg = _interp_lat(_NMF_HYD_AVG, abs_lat)
    if day_of_year is None:
        coef = avg
    else:
        amp = _interp_lat(_NMF_HYD_AMP, abs_lat)
        phase = np.where(lat < 0.0, 365.25 / 2.0, 0.0)  # southern hemisphere: half a year
        cos_t = np.cos(2.0 * np.pi * (np.asarray(day_of_year) - 28.0 + phase) / 365.25)
        coef = avg - amp * cos_t
    m_hyd = _marini(sin_el, coef[0], coef[1], coef[2])
    h_km = np.asarray(height_m, dtype=np.float64) / 1e3
    m_hyd = m_hyd + (1.0 / sin_el - _marini(sin_el, *_NMF_HT)) * h_km
    wet = _interp_lat(_NMF_WET, abs_lat)
    m_wet = _marini(sin_el, wet[0], wet[1], wet[2])
    return m_hyd, m_wet


def tropo_delay_m(lat_rad, height_m, el_rad, relative_humidity=0.5, day_of_year=None):
    """Slant tropospheric delay (m): Saastamoinen zenith delays x Niell mapping functions.

    Returns 0 for elevations <= 0 or heights outside [-500 m, 10 km].
    """
    zhd, zwd = saastamoinen_zenith_m(lat_rad, height_m, relative_humidity)
    m_hyd, m_wet = niell_mapping(el_rad, lat_rad, height_m, day_of_year)
    h = np.asarray(height_m, dtype=np.float64)
    ok = (np.asarray(el_rad) > 0.0) & (h > -500.0) & (h < 1e4)
    return np.where(ok, zhd * m_hyd + zwd * m_wet, 0.0)


# Niell annual-mean hydrostatic and wet coefficient rows (a, b, c, a_w, b_w, c_w) and their
# slopes between the tabulated latitudes (np.interp's rule), for the scalar evaluation of the
# compiled SPP kernel (estimators.gnss._pvt_kernel)
_NMF_ROWS = np.vstack([_NMF_HYD_AVG, _NMF_WET])
_NMF_SLOPES = np.diff(_NMF_ROWS, axis=1) / np.diff(_NMF_LAT_DEG)
