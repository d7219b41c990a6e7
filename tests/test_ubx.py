"""u-blox UBX: real captures (incl. bad checksum/header/EOF), walk log, LNAV/CNAV ephemeris,
encoders."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from estimators.gnss import orbit
from estimators.gnss.time import C_MPS, gps_to_utc_ns, utc_ns_to_gps
from recorders import ubx
from recorders.gps_cnav import is_cnav
from recorders.messages import GnssRaw, GpsQuality, GpsVelocity, NavSatFix

WALK = "rtklibexplorer-gnss-imu/walk_0827/gnss_1730.ubx"


@pytest.mark.parametrize("name, counters", [
    ("pygpsdata-BADCK2.log", {"bad_checksum": 2, "ubx": 25}),
    ("pygpsdata-BADEOF1.log", {"truncated": 1, "ubx": 3}),
    ("pygpsdata-BADEOF2.log", {"truncated": 1, "ubx": 2}),
    ("pygpsdata-BADEOF3.log", {"truncated": 1, "ubx": 2}),
    ("pygpsdata-BADHDR.log", {"bad_header": 1, "ubx": 2}),
    ("pygpsdata-MIXED3BADCK.log", {"bad_checksum": 1, "ubx": 1, "nmea": 3}),
    ("pygpsdata-MIXED-RTCM3.log", {"rtcm3": 7, "ubx": 1, "nmea": 2}),
    ("pygpsdata-MIXED-RTCM3BADCRC.log", {"rtcm3": 6, "ubx": 1, "nmea": 2}),
    ("pygpsdata-MIXED.log", {"ubx": 300, "bad_checksum": 0}),
])
def test_pyubx2_captures_counters(shared, name, counters):
    res = ubx.decode_ubx_bytes(shared(f"pyubx2/tests/{name}").read_bytes())
    for key, value in counters.items():
        assert getattr(res.stats, key) == value, key
    assert res.stats.decode_errors == 0


def test_every_pyubx2_file_decodes(shared):
    files = sorted(shared("pyubx2/tests").glob("*.log")) + sorted(
        shared("pyubx2/examples").glob("*.ubx"))
    assert len(files) >= 30
    for path in files:
        res = ubx.decode_ubx_bytes(path.read_bytes())
        assert res.stats.ubx + res.stats.nmea > 0, path.name
        assert res.stats.decode_errors == 0, path.name


def test_values_match_pyubx2_expectations(shared):
    expected = json.loads(shared("pyubx2/expected_test_stream.json").read_text())
    rawx = ubx.decode_ubx_bytes(shared("pyubx2/tests/pygpsdata-RXMRAWX.log").read_bytes()).raw
    first = expected["testRXMRAWXLOG"]["expected"][0]
    assert len(rawx) == len(expected["testRXMRAWXLOG"]["expected"]) == 14
    r = rawx[0]
    assert (r.week, r.rcv_tow_s, len(r.prn)) == (2327, 223793.0, 23)
    assert f"prMes_01={float(r.pseudorange_m[0])!r}," in first
    assert f"doMes_01={float(r.doppler_hz[0])!r}," in first
    assert (chr(r.system[0]), r.prn[0], r.signal[0], r.cn0_dbhz[0]) == ("G", 11, "1C", 43)
    assert (chr(r.system[1]), r.signal[1]) == ("C", "2I") and r.lock_time_s[0] == 64.5
    assert r.pseudorange_std_m[0] == pytest.approx(0.16)
    assert r.stamp_ns == int(round((315964800 + 2327 * 604800 + 223793 - 18) * 1e9))
    nav = ubx.decode_ubx_bytes(shared("pyubx2/tests/pygpsdata-NAV.log").read_bytes())
    fix = nav.fixes[0]
    assert (fix.lat_deg, fix.lon_deg, fix.height_m) == (53.4507228, -2.2402855, 91.184)
    assert fix.covariance_enu_m2[0] == pytest.approx(1.491**2)
    q = nav.qualities[0]
    assert q.fix_type == 3 and q.num_sats_used == 26 and not math.isnan(q.hdop)
    assert len(q.satellites) > 0 and any(s.used for s in q.satellites)


def test_walk_log(shared):
    res = ubx.decode_ubx_bytes(shared(WALK).read_bytes())
    assert (len(res.fixes), len(res.velocities), len(res.raw)) == (536, 536, 536)
    assert res.stats.bad_checksum == res.stats.garbage_bytes == res.stats.decode_errors == 0
    assert len(res.sentences) == 536 * 3 + 402
    assert all(len(r.prn) == 72 for r in res.raw[:5])
    # NAV-PVT (receiver UTC) and RAWX (GPS time -> UTC via leap seconds) on one time base
    dt_ns = np.array([f.stamp_ns - r.stamp_ns for f, r in zip(res.fixes, res.raw, strict=False)])
    assert np.abs(dt_ns).max() < 2_000_000
    gps_tracked = {int(p) for r in res.raw
                   for s, p in zip(r.system, r.prn, strict=True) if s == ord("G")}
    lnav = {e.ephemeris.prn: e.ephemeris for e in res.ephemerides if not is_cnav(e.ephemeris)}
    cnav = {e.ephemeris.prn: e.ephemeris for e in res.ephemerides if is_cnav(e.ephemeris)}
    # LNAV: the satellites whose L1 C/A subframes 1-3 are all in the log; CNAV (L2C/L5 messages
    # 10, 11, 30): all modernised satellites; PRN 2 (no SFRBX at all) and 15 (one LNAV subframe 2,
    # no CNAV) cannot have one: see tests/test_gps_cnav.py
    assert sorted(lnav) == [10, 23, 27, 32]
    assert sorted(cnav) == [8, 10, 18, 23, 24, 27, 32]
    assert set(lnav) | set(cnav) == gps_tracked - {2, 15}
    assert res.stats.cnav_bad_crc == 0
    ephs = {**lnav, **{prn + 100: e for prn, e in cnav.items()}}
    # ephemerides are consistent with the measured pseudoranges: residuals share one clock bias
    fix = res.fixes[100]
    raw = res.raw[100]
    h = fix.height_m
    la, lo = math.radians(fix.lat_deg), math.radians(fix.lon_deg)
    a, e2 = 6378137.0, 6.69437999014e-3
    n = a / math.sqrt(1 - e2 * math.sin(la) ** 2)
    user = np.array([(n + h) * math.cos(la) * math.cos(lo), (n + h) * math.cos(la) * math.sin(lo),
                     (n * (1 - e2) + h) * math.sin(la)])
    resid = []
    for key, eph in ephs.items():
        prn = key % 100
        k = [i for i in range(len(raw.prn)) if raw.system[i] == ord("G") and raw.prn[i] == prn
             and raw.signal[i] == "1C"]
        if not k or math.isnan(raw.pseudorange_m[k[0]]):
            continue
        pr = raw.pseudorange_m[k[0]]
        geo = orbit.satellite_state_at_reception(eph, raw.week, raw.rcv_tow_s, user)
        resid.append(pr - float(np.squeeze(geo.range_m))
                     + C_MPS * float(np.squeeze(geo.state.clock_bias_s)))
    assert len(resid) >= 10
    assert np.ptp(resid) < 60.0  # ionosphere/troposphere/noise; a wrong scale gives km


def test_ephemeris_sfrbx_round_trip():
    from estimators.gnss.ephemeris import GpsEphemeris
    eph = GpsEphemeris(prn=5, week=2381, toe_s=410400.0, toc_s=410400.0, af0_s=1.2e-4,
                       af1_sps=-3.4e-12, af2_sps2=0.0, tgd_s=-1.1e-8, sqrt_a_sqrtm=5153.6,
                       e=0.0123, i0_rad=0.96, omega0_rad=-2.1, omega_rad=0.7, m0_rad=1.9,
                       delta_n_radps=4.5e-9, idot_radps=-3e-10, omegadot_radps=-8e-9,
                       cuc_rad=1e-6, cus_rad=-2e-6, crc_m=250.5, crs_m=-30.25, cic_rad=5e-8,
                       cis_rad=-6e-8, iode=77, iodc=333 & 0x3FF, health=0, ura_m=2.4)
    eph = GpsEphemeris.from_dict({**eph.to_dict(), "iodc": (1 << 8) | 77})
    frames = ubx.encode_ephemeris(eph, tow_s=409200)
    dec = ubx.UbxDecoder()
    dec.week = 2381
    out = []
    for item in ubx.MixedStreamParser().feed(frames):
        out += dec.feed(item)
    assert len(out) == 1
    got = out[0].ephemeris
    lsb = {"toe_s": 16, "toc_s": 16, "af0_s": 2**-31, "af1_sps": 2**-43, "af2_sps2": 2**-55,
           "tgd_s": 2**-31, "sqrt_a_sqrtm": 2**-19, "e": 2**-33, "crc_m": 2**-5, "crs_m": 2**-5,
           "cuc_rad": 2**-29, "cus_rad": 2**-29, "cic_rad": 2**-29, "cis_rad": 2**-29,
           "i0_rad": 2**-31 * math.pi, "omega0_rad": 2**-31 * math.pi,
           "omega_rad": 2**-31 * math.pi, "m0_rad": 2**-31 * math.pi,
           "delta_n_radps": 2**-43 * math.pi, "omegadot_radps": 2**-43 * math.pi,
           "idot_radps": 2**-43 * math.pi}
    for name, want in eph.to_dict().items():
        assert getattr(got, name) == pytest.approx(want, abs=lsb.get(name, 0) * 0.51), name
    assert ubx.encode_ephemeris(got, tow_s=409200) == frames
    assert ubx.resolve_week(2381 % 1024, 2381) == 2381
    assert ubx.resolve_week(1, 2047) == 2049 and ubx.resolve_week(1023, 2049) == 2047


def test_nav_pvt_and_rawx_encoders_round_trip():
    stamp = 1_756_402_221_750_000_000
    fix = NavSatFix(stamp, 40.0966916, -105.1471665, 1580.048, 0, (0.04, 0, 0, 0, 0.04, 0, 0, 0,
                                                                    0.09), 2)
    vel = GpsVelocity(stamp, (0.5, -1.25, 0.1))
    q = GpsQuality(stamp, fix_type=3, pdop=1.14, num_sats_used=25)
    week, tow = utc_ns_to_gps(stamp)
    raw = GnssRaw(stamp, tow, week, np.array([ord("G"), ord("E")], np.uint8),
                  np.array([10, 14], np.uint8), ["1C", "5Q"], np.array([2.0e7, np.nan]),
                  np.array([1.1e8, 9.0e7]), np.array([794.5, -12.25]), np.array([47.0, 33.0]),
                  np.array([64.5, 1.0]), np.array([0.16, 0.32]))
    res = ubx.decode_ubx_bytes(b"\x00garbage" + ubx.encode_nav_pvt(fix, vel, q)
                               + ubx.encode_rxm_rawx(raw) + b"\xb5")
    f = res.fixes[0]
    assert f.stamp_ns == stamp and (f.lat_deg, f.lon_deg) == (40.0966916, -105.1471665)
    assert f.height_m == 1580.048 and f.covariance_enu_m2[0] == pytest.approx(0.04)
    assert res.velocities[0].vel_enu_mps == pytest.approx((0.5, -1.25, 0.1))
    assert res.qualities[0].pdop == 1.14 and res.qualities[0].num_sats_used == 25
    r = res.raw[0]
    assert r.stamp_ns == stamp and r.signal == ["1C", "5Q"] and math.isnan(r.pseudorange_m[1])
    assert r.doppler_hz.tolist() == [794.5, -12.25] and r.prn.tolist() == [10, 14]
    assert res.stats.truncated == 1 and res.stats.garbage_bytes >= 8


def _gps_bits(words: list[int], start: int, n: int, signed: bool = False) -> int:
    """Independent slicer: IS-GPS-200 1-based subframe bit numbers (30-bit words, parity
    included) over u-blox SFRBX words (2 pad bits, then the 30 bits)."""
    s = "".join(format(w, "032b")[2:] for w in words)[start - 1:start - 1 + n]
    v = int(s, 2)
    return v - (1 << n) if signed and s[0] == "1" else v


def test_lnav_page18_klobuchar_exact_scaling_and_stamp():
    """Subframe 4 page 18 (SV ID 56): α_n = k·2^(-30, -27, -24, -24) s/sc^n, β_n =
    k·2^(11, 14, 16, 16) s/sc^n (IS-GPS-200 Table 20-X); held until the week is known."""
    ka, kb = (10, 2, -4, -8), (43, 3, -2, -5)
    alpha = tuple(k * 2.0**e for k, e in zip(ka, (-30, -27, -24, -24), strict=True))
    beta = tuple(k * 2.0**e for k, e in zip(kb, (11, 14, 16, 16), strict=True))
    words = ubx.encode_lnav_iono_page(alpha, beta, tow_s=409218)
    # field positions of IS-GPS-200 Fig. 20-1 sheet 8 (word 3 starts at bit 61)
    assert _gps_bits(words, 63, 6) == 56 and _gps_bits(words, 50, 3) == 4
    got_k = [_gps_bits(words, b, 8, True) for b in (69, 77, 91, 99)]
    got_kb = [_gps_bits(words, b, 8, True) for b in (107, 121, 129, 137)]
    assert (tuple(got_k), tuple(got_kb)) == (ka, kb)

    stamp = 1_756_402_221_750_000_000
    week, tow = utc_ns_to_gps(stamp)
    raw = GnssRaw(stamp, tow, week, np.array([ord("G")], np.uint8), np.array([10], np.uint8),
                  ["1C"], np.array([2.0e7]), np.array([1.1e8]), np.array([794.5]),
                  np.array([47.0]), np.array([64.5]), np.array([0.16]))
    frames = ubx.encode_iono(alpha, beta, prn=10, tow_s=409218)
    other = ubx.encode_lnav_iono_page(alpha, beta, 409218)
    other[2] = (other[2] & ~(0x3F << 22)) | (55 << 22)  # SV ID 55: page 17, not page 18
    stream = (frames + ubx.encode_rxm_sfrbx(10, other) + frames + ubx.encode_rxm_rawx(raw)
              + frames)
    res = ubx.decode_ubx_bytes(stream)
    assert len(res.ionos) == 1  # once per distinct set, stamped after the RAWX gave the week
    ion = res.ionos[0]
    assert ion.alpha == alpha and ion.beta == beta and ion.source == "lnav"
    assert ion.stamp_ns == gps_to_utc_ns(int(week), 409224.0)  # HOW: start of the next subframe
    assert ubx.decode_lnav_iono(ubx.lnav_data_bits(other)) is None
