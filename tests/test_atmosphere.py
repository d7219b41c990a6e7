"""Klobuchar (IS-GPS-200 §20.3.3.5.2.5) and Saastamoinen + Niell troposphere."""

import math

import numpy as np
import pytest

from estimators.gnss import atmosphere as atm
from estimators.gnss.time import C_MPS, F_L1_HZ, F_L2_HZ

ALPHA = (0.9313e-08, 0.1490e-07, -0.5960e-07, -0.1192e-06)  # brdc1180.21n header
BETA = (0.8806e05, 0.4915e05, -0.1311e06, -0.3277e06)


def _klobuchar_by_hand(lat_deg, lon_deg, el_deg, az_deg, tow):
    """Scalar transcription of the ICD flow chart (semicircles), for one point."""
    el = el_deg / 180.0
    psi = 0.0137 / (el + 0.11) - 0.022
    phi_i = min(max(lat_deg / 180.0 + psi * math.cos(math.radians(az_deg)), -0.416), 0.416)
    lam_i = lon_deg / 180.0 + psi * math.sin(math.radians(az_deg)) / math.cos(phi_i * math.pi)
    phi_m = phi_i + 0.064 * math.cos((lam_i - 1.617) * math.pi)
    t = (4.32e4 * lam_i + tow) % 86400.0
    f = 1.0 + 16.0 * (0.53 - el) ** 3
    amp = max(sum(a * phi_m**n for n, a in enumerate(ALPHA)), 0.0)
    per = max(sum(b * phi_m**n for n, b in enumerate(BETA)), 72000.0)
    x = 2.0 * math.pi * (t - 50400.0) / per
    return f * (5e-9 + amp * (1 - x * x / 2 + x**4 / 24)) if abs(x) < 1.57 else f * 5e-9


@pytest.mark.parametrize("lat,lon,el,az,tow", [
    (43.56, 1.48, 30.0, 120.0, 50400.0 - 4.32e4 * 1.48 / 180.0),
    (40.0, -105.1, 15.0, 300.0, 3 * 86400 + 63_000.0),
    (-33.9, 151.2, 60.0, 10.0, 12_345.0),
    (70.0, 20.0, 5.0, 200.0, 40_000.0),
])
def test_klobuchar_matches_hand_flow_chart(lat, lon, el, az, tow):
    got = atm.klobuchar_delay_s(np.radians(lat), np.radians(lon), np.radians(el),
                                np.radians(az), tow, ALPHA, BETA)
    assert float(got) == pytest.approx(_klobuchar_by_hand(lat, lon, el, az, tow), rel=1e-12)


def test_klobuchar_night_floor_and_scaling():
    # zenith at local 02:00: 5 ns night value times the obliquity factor at 90 deg (=1.0)
    f_zenith = 1.0 + 16.0 * (0.53 - 0.5) ** 3
    night = atm.klobuchar_delay_s(0.7, 0.0, np.pi / 2, 0.0, 2 * 3600.0, ALPHA, BETA)
    assert float(night) == pytest.approx(5e-9 * f_zenith, rel=1e-12)
    # low elevation: obliquity ~3; daytime peak (14:00 local) larger than night
    low = atm.klobuchar_delay_s(0.7, 0.0, np.radians(5), 0.0, 14 * 3600.0, ALPHA, BETA)
    assert float(low) >= 5e-9 * (1.0 + 16.0 * (0.53 - 5.0 / 180.0) ** 3) > 3 * 5e-9
    l1 = atm.klobuchar_delay_m(0.7, 0.0, 0.5, 1.0, 50000.0, ALPHA, BETA)
    l2 = atm.klobuchar_delay_m(0.7, 0.0, 0.5, 1.0, 50000.0, ALPHA, BETA, freq_hz=F_L2_HZ)
    assert float(l2 / l1) == pytest.approx((F_L1_HZ / F_L2_HZ) ** 2)
    assert 1.0 < float(l1) < 30.0 and float(l1) == pytest.approx(
        C_MPS * float(atm.klobuchar_delay_s(0.7, 0.0, 0.5, 1.0, 50000.0, ALPHA, BETA)))


def test_standard_atmosphere_published_values():
    assert float(atm.standard_atmosphere(0.0)[0]) == pytest.approx(1013.25)
    assert float(atm.standard_atmosphere(1000.0)[0]) == pytest.approx(898.7, abs=0.1)
    assert float(atm.standard_atmosphere(5000.0)[0]) == pytest.approx(540.2, abs=0.2)


def test_saastamoinen_zenith_and_mapping():
    zhd, zwd = atm.saastamoinen_zenith_m(np.radians(45.0), 0.0)
    assert float(zhd) == pytest.approx(0.0022768 * 1013.25, rel=1e-9)  # 2.307 m
    assert 0.05 < float(zwd) < 0.3
    m_h, m_w = atm.niell_mapping(np.pi / 2, np.radians(45.0), 0.0)
    assert float(m_h) == pytest.approx(1.0, abs=1e-3) and float(m_w) == pytest.approx(1.0,
                                                                                     abs=1e-3)
    m5_h, m5_w = atm.niell_mapping(np.radians(5.0), np.radians(45.0), 0.0)
    assert 9.5 < float(m5_h) < 10.5 and 10.0 < float(m5_w) < 11.5  # NMF at 5 deg ~ 10.1/10.6
    el = np.radians(np.linspace(3, 90, 40))
    d = atm.tropo_delay_m(np.radians(45.0), 100.0, el)
    assert np.all(np.diff(d) < 0)
    assert 2.2 < d[-1] < 2.7 and 20.0 < float(atm.tropo_delay_m(0.8, 0.0, np.radians(5))) < 30
    assert float(atm.tropo_delay_m(0.8, 0.0, -0.1)) == 0.0
    # thinner air at altitude
    assert float(atm.tropo_delay_m(0.7, 1600.0, 0.5)) < float(atm.tropo_delay_m(0.7, 0.0, 0.5))
    # seasonal term changes the hydrostatic mapping only slightly
    winter = atm.niell_mapping(np.radians(5.0), np.radians(45.0), 0.0, day_of_year=28)[0]
    summer = atm.niell_mapping(np.radians(5.0), np.radians(45.0), 0.0, day_of_year=210)[0]
    assert 0.0 < abs(float(winter - summer)) < 0.1
