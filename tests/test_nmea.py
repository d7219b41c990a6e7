"""NMEA: gpsd regression logs vs their .chk files, checksums, epochs, encoder."""

from __future__ import annotations

import datetime as dt
import json
import math

import pytest

from recorders import nmea
from recorders.messages import FIX_GPS, GpsQuality, GpsVelocity, NavSatFix, SatelliteStatus


def _tpv(chk_path):
    out = []
    for line in chk_path.read_text(errors="replace").splitlines():
        if line.startswith('{"class":"TPV"'):
            j = json.loads(line)
            if "lat" in j and j.get("mode", 0) >= 2:
                out.append(j)
    return out


def test_every_gpsd_log_is_handled_and_nmea_fixes_match_chk(shared):
    logs = sorted(shared("gpsd/daemon").glob("*.log"))
    assert len(logs) >= 80
    nmea_logs = matched_total = tpv_total = undecoded = 0
    for path in logs:
        res = nmea.decode_nmea_bytes(path.read_bytes())
        if res.stats.sentences < 10:  # binary protocol (SiRF, TSIP, UBX, GREIS, ...)
            undecoded += 1
            assert res.stats.garbage_bytes > 0
            continue
        nmea_logs += 1
        tpv = _tpv(path.with_name(path.name + ".chk"))
        ours = [(f.lat_deg, f.lon_deg) for f in res.fixes]
        matched = sum(any(abs(la - j["lat"]) < 2e-6 and abs(lo - j["lon"]) < 2e-6
                          for la, lo in ours) for j in tpv)
        matched_total += matched
        tpv_total += len(tpv)
        if len(tpv) >= 5 and "ublox" not in path.name and "ericsson" not in path.name:
            assert matched >= 0.85 * len(tpv), path.name
    assert nmea_logs >= 55 and undecoded >= 20
    assert matched_total >= 0.85 * tpv_total


def test_epoch_join_and_times_tn204(shared):
    path = shared("gpsd/daemon/tn204.log")
    res = nmea.decode_nmea_bytes(path.read_bytes())
    first = res.fixes[0]
    assert dt.datetime.fromtimestamp(first.stamp_ns / 1e9, dt.UTC) == dt.datetime(
        2002, 10, 26, 23, 1, 48, tzinfo=dt.UTC)
    assert (first.lat_deg, first.lon_deg) == pytest.approx((33.810083333, -118.3521), abs=1e-8)
    gga = next(f for f in res.fixes if f.stamp_ns % 60_000_000_000 == 49_000_000_000)
    assert gga.height_m == pytest.approx(49.4 - 32.4) and gga.status == FIX_GPS
    # gpsd's first SKY with satellites: 8 in view, 5 used (7, 8, 27, 28, 29), PRN 7 C/N0 44
    q = next(q for q in res.qualities if q.satellites)
    assert (q.hdop, q.pdop, q.vdop, q.fix_type) == (1.7, 4.2, 3.8, 3)
    assert len(q.satellites) == 8 and q.num_sats_used == 5
    assert sorted(s.prn for s in q.satellites if s.used) == [7, 8, 27, 28, 29]
    s7 = next(s for s in q.satellites if s.prn == 7)
    assert (s7.system, s7.cn0_dbhz, s7.elevation_deg, s7.azimuth_deg) == ("G", 44, 43, 197)
    assert len(res.sentences) == res.stats.sentences == 48


def test_checksum_files(shared):
    good = nmea.decode_nmea_bytes(
        shared("gnss_lib_py/unit_test/nmea/nmea_w_correct_checksum.nmea").read_bytes())
    bad = nmea.decode_nmea_bytes(
        shared("gnss_lib_py/unit_test/nmea/nmea_w_wrong_checksum.nmea").read_bytes())
    assert good.stats.bad_checksum == 0 and good.stats.sentences > 0
    assert bad.stats.bad_checksum > 0 and bad.stats.sentences < good.stats.sentences


def test_line_parser_counts_and_talkers():
    p = nmea.NmeaLineParser()
    good = nmea.encode_sentence("GNGGA,120000.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
    out = p.feed(b"\x00\xffjunk" + good.encode() + b"\r\n$GPGGA,bad*00\r\n" + good[:20].encode())
    assert out == [good] and p.stats.bad_checksum == 1 and p.stats.garbage_bytes >= 6
    out = p.feed(good[20:].encode() + b"\n")
    assert out == [good]
    assert nmea.nmea_satellite("GL", 70) == ("R", 6) and nmea.nmea_satellite("GP", 40) == (
        "S", 127)
    assert nmea.nmea_satellite("GA", 11) == ("E", 11) and nmea.nmea_satellite("GN", 405) == (
        "C", 5)


def test_midnight_rollover_and_given_date():
    dec = nmea.NmeaDecoder(date=dt.date(2020, 1, 1), emit_sentences=False)
    out = []
    for t in ("235959.00", "000000.00"):
        out += dec.feed_sentence(nmea.encode_sentence(
            f"GPGGA,{t},4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"))
    out += dec.flush()
    fixes = [m for m in out if isinstance(m, NavSatFix)]
    assert [f.stamp_ns for f in fixes] == [
        int(dt.datetime(2020, 1, 1, 23, 59, 59, tzinfo=dt.UTC).timestamp()) * 10**9,
        int(dt.datetime(2020, 1, 2, tzinfo=dt.UTC).timestamp()) * 10**9]


def test_encoder_round_trip():
    stamp = int(dt.datetime(2024, 5, 6, 7, 8, 9, 500000, tzinfo=dt.UTC).timestamp()
                * 1e9)
    fix = NavSatFix(stamp, -33.8568, 151.2153, 58.0)
    vel = GpsVelocity(stamp, (3.0, 4.0, 0.0))
    sats = [SatelliteStatus("G", p, 40.0 + p, 10.0 + p, 100.0 + p, p % 2 == 1)
            for p in (1, 3, 5, 8, 13)]
    q = GpsQuality(stamp, 3, 0.9, 1.4, 1.7, 4, sats)
    text = "\r\n".join(nmea.encode_epoch(fix, vel, q, geoid_sep_m=22.5)) + "\r\n"
    res = nmea.decode_nmea_bytes(text.encode())
    assert res.stats.bad_checksum == 0 and len(res.fixes) == 1
    f = res.fixes[0]
    assert f.stamp_ns == stamp and f.lat_deg == pytest.approx(-33.8568, abs=1e-7)
    assert f.lon_deg == pytest.approx(151.2153, abs=1e-7) and f.height_m == pytest.approx(58.0)
    v = res.velocities[0].vel_enu_mps
    assert v[:2] == pytest.approx((3.0, 4.0), abs=2e-3) and math.isnan(v[2])
    rq = res.qualities[0]
    assert (rq.hdop, rq.vdop, rq.pdop, rq.num_sats_used) == (0.9, 1.4, 1.7, 4)
    assert [(s.prn, s.used, s.cn0_dbhz) for s in rq.satellites] == [
        (s.prn, s.used, s.cn0_dbhz) for s in sats]
