"""GPS CNAV (L2C/L5) decoding from u-blox RXM-SFRBX (recorders.gps_cnav): CRC-24Q, exact field
values of a real message, and the ephemerides of the rtklibexplorer walk_0827 X20 log checked
against LNAV orbits and against RAWX pseudoranges at the RTK reference position."""

from __future__ import annotations

import dataclasses
import math
import struct

import numpy as np
import pytest
from pyubx2 import UBXReader

from estimators.gnss import orbit
from estimators.gnss.atmosphere import klobuchar_delay_s, tropo_delay_m
from estimators.gnss.ephemeris import GpsEphemeris
from estimators.gnss.geodesy import elevation_azimuth, geodetic_to_ecef
from estimators.gnss.time import C_MPS
from recorders import cdr, gps_cnav, ubx
from recorders.importers import import_sources
from recorders.messages import Ephemeris
from tests.conftest import shared_file

WALK = "rtklibexplorer-gnss-imu/walk_0827"
LOG_TOW_S = np.arange(408640.0, 408771.0, 5.0)  # GPS time of week spanned by the log
GEOID_M = -21.387  # .pos heights are above MSL at this site (SOURCES.md pitfalls)


def test_crc24q_check_value():
    assert gps_cnav.crc24q(b"123456789") == 0xCDE703  # the CRC-24Q catalogue check value


def _with_crc(bits276: int) -> int:
    return (bits276 << 24) | gps_cnav.crc24q(bits276.to_bytes(35, "big"))


def test_crc_rejects_every_single_bit_flip():
    rng = np.random.default_rng(7)
    body = (0x8B << 268) | int.from_bytes(rng.bytes(34), "big") >> 4  # 276 bits, preamble
    msg = _with_crc(body)
    assert gps_cnav.crc_ok(msg)
    assert not any(gps_cnav.crc_ok(msg ^ (1 << k)) for k in range(300))
    words = [(msg << 20 >> (32 * (9 - i))) & 0xFFFFFFFF for i in range(10)]
    assert gps_cnav.cnav_bits(words) == msg
    asm = gps_cnav.CnavAssembler()
    bad = list(words)
    bad[4] ^= 1 << 17
    assert asm.feed(23, "5I", bad) is None and asm.bad_crc == 1 and not asm.messages


def test_cdr_round_trip_keeps_the_cnav_terms():
    eph = GpsEphemeris(prn=23, week=2381, toe_s=408600.0, toc_s=408600.0, af0_s=1e-4,
                       af1_sps=1e-12, af2_sps2=0.0, tgd_s=-8e-9, sqrt_a_sqrtm=5153.8, e=0.0056,
                       i0_rad=0.98, omega0_rad=1.18, omega_rad=-2.84, m0_rad=-1.35,
                       delta_n_radps=3.9e-9, idot_radps=4.5e-10, omegadot_radps=-7.7e-9,
                       cuc_rad=-1e-6, cus_rad=8.8e-6, crc_m=223.6, crs_m=-21.6, cic_rad=5.9e-8,
                       cis_rad=-3.3e-8, fit_interval_h=3.0, adot_mps=0.0063,
                       delta_n_dot_radps2=-6.8e-14)
    msg = Ephemeris(1_756_402_242_000_000_000, eph)
    back = cdr.decode("navscope_msgs/msg/GpsEphemeris", cdr.encode(msg))
    assert back.ephemeris == eph and back.stamp_ns == msg.stamp_ns


# --------------------------------------------------------------------------- the real walk log


@pytest.fixture(scope="module")
def walk():
    """(decoder, decoded result, SFRBX records as (gnssId, svId, sigId, words)) of the log."""
    path = shared_file(f"{WALK}/gnss_1730.ubx")
    data = path.read_bytes()
    parser, dec, res = ubx.MixedStreamParser(), ubx.UbxDecoder(), ubx.UbxResult()
    records = []
    for item in parser.feed(data) + parser.finish():
        if isinstance(item, ubx.UbxFrame) and (item.cls, item.msg_id) == (0x02, 0x13):
            g, sv, sig, _, nw = struct.unpack_from("<BBBBB", item.payload)
            records.append((g, sv, sig, list(struct.unpack_from(f"<{nw}I", item.payload, 8))))
        res.add(dec.feed(item))
    res.add(dec.flush())
    return dec, res, records


def _split(res):
    lnav = {e.ephemeris.prn: e.ephemeris for e in res.ephemerides
            if not gps_cnav.is_cnav(e.ephemeris)}
    cnav = {e.ephemeris.prn: e.ephemeris for e in res.ephemerides
            if gps_cnav.is_cnav(e.ephemeris)}
    return lnav, cnav


def test_every_real_cnav_record_passes_its_crc_and_a_flip_fails(walk):
    _, _, records = walk
    cnav = [w for g, _, sig, w in records if g == 0 and sig in gps_cnav.CNAV_SIGNALS]
    assert len(cnav) == 148  # 40 on L2 CM (sigId 4), 108 on L5 I (sigId 6)
    bits = [gps_cnav.cnav_bits(w) for w in cnav]
    assert all(b is not None and gps_cnav.crc_ok(b) for b in bits)
    assert not any(gps_cnav.crc_ok(bits[0] ^ (1 << k)) for k in range(300))


def _field(words: list[int], start: int, n: int, signed: bool = False) -> int:
    """Independent slicer: IS-GPS-200 1-based bit numbers over the words as a '0'/'1' string."""
    s = "".join(format(w, "032b") for w in words)[start - 1:start - 1 + n]
    v = int(s, 2)
    return v - (1 << n) if signed and s[0] == "1" else v


def test_exact_values_of_one_real_message(walk):
    _, _, records = walk
    words = next(w for g, sv, sig, w in records if (g, sv, sig) == (0, 23, 6)
                 and _field(w, 15, 6) == 10)  # PRN 23's first L5 message type 10
    m = gps_cnav.decode_cnav_message(gps_cnav.cnav_bits(words))
    sc = gps_cnav.GPS_PI
    expected = {  # literal values (IS-GPS-200 Table 30-I scale factors of the raw integers)
        "prn": 23, "type": 10, "tow_s": 408654, "week": 2381, "health_l1": 0, "health_l2": 0,
        "health_l5": 1, "top_s": 385200, "ura_ed_index": -3, "toe_s": 408600,
        "delta_a_m": 618.8984375, "adot_mps": 0.006304264068603516,
        "delta_n0_radps": 3.905341244567088e-09, "delta_n0_dot_radps2": -6.792623899871825e-14,
        "m0_rad": -1.3484211522048564, "e": 0.005597639305051416,
        "omega_rad": -2.839694020242785}
    for name, want in expected.items():
        assert m[name] == want, name
    # the same values from the independent slicer
    assert (m["week"], m["top_s"], m["toe_s"]) == (
        _field(words, 39, 13), _field(words, 55, 11) * 300, _field(words, 71, 11) * 300)
    assert m["delta_a_m"] == _field(words, 82, 26, True) * 2.0**-9
    assert m["adot_mps"] == _field(words, 108, 25, True) * 2.0**-21
    assert m["delta_n0_radps"] == _field(words, 133, 17, True) * 2.0**-44 * sc
    assert m["delta_n0_dot_radps2"] == _field(words, 150, 23, True) * 2.0**-57 * sc
    assert m["m0_rad"] == _field(words, 173, 33, True) * 2.0**-32 * sc
    assert m["e"] == _field(words, 206, 33) * 2.0**-34
    assert m["omega_rad"] == _field(words, 239, 33, True) * 2.0**-32 * sc
    assert _field(words, 277, 24) == gps_cnav.crc24q(
        (gps_cnav.cnav_bits(words) >> 24).to_bytes(35, "big"))


def test_walk_has_an_ephemeris_for_every_gps_satellite_that_can_have_one(walk):
    dec, res, records = walk
    lnav, cnav = _split(res)
    tracked = {int(p) for r in res.raw for s, p in zip(r.system, r.prn, strict=True)
               if s == ord("G")}
    assert tracked == {2, 8, 10, 15, 18, 23, 24, 27, 32}
    assert sorted(lnav) == [10, 23, 27, 32] and sorted(cnav) == [8, 10, 18, 23, 24, 27, 32]
    assert dec.cnav.bad_crc == 0
    # PRN 2 (L1 C/A only, 74 epochs at ~27 dB-Hz) and PRN 15 (~25 dB-Hz L1, ~21 dB-Hz L2) cannot
    # have one: PRN 2 has no SFRBX record at all, PRN 15 a single LNAV subframe 2 (no subframe 1
    # or 3 of any frame, so no IODC/IODE match either) and no CNAV message.
    per_sv = {sv: [(sig, w) for g, s, sig, w in records if g == 0 and s == sv] for sv in (2, 15)}
    assert per_sv[2] == []
    assert len(per_sv[15]) == 1 and per_sv[15][0][0] == 0
    only = ubx.lnav_data_bits(per_sv[15][0][1])
    assert ubx.lnav_subframe_id(only) == 2
    assert set(lnav) | set(cnav) == tracked - {2, 15}


def test_walk_import_stores_lnav_and_cnav(tmp_path):
    out = import_sources([shared_file(f"{WALK}/gnss_1730.ubx")])
    eph = out.messages("/gnss/ephemeris")
    assert {e.ephemeris.prn for e in eph} == {8, 10, 18, 23, 24, 27, 32}
    assert any("CNAV for PRN 8, 10, 18, 23, 24, 27, 32" in n for n in out.notes)
    out.write(tmp_path / "walk.mcap")
    from recorders.mcap_io import Recording
    back = [m.ephemeris for _, _, m in Recording(tmp_path / "walk.mcap").read_messages(
        ["/gnss/ephemeris"])]
    assert back == [e.ephemeris for e in eph]


def test_walk_broadcast_ionosphere_exact_values_and_spp_gain(walk, tmp_path):
    """The log's CNAV type-30 Klobuchar terms: two sets (satellites uploaded at different times),
    each emitted once, exact raw integers, kept by the MCAP; with them the L1 SPP height against
    the RTK reference loses its ionospheric lift (measured: mean up error +6.8 -> -2.5 m)."""
    _, _, records = walk
    words = next(w for g, _, sig, w in records if g == 0 and sig in gps_cnav.CNAV_SIGNALS
                 and _field(w, 15, 6) == 30)
    m30 = gps_cnav.decode_cnav_message(gps_cnav.cnav_bits(words))
    assert m30["alpha"][0] == _field(words, 193, 8, True) * 2.0**-30
    assert m30["beta"][3] == _field(words, 249, 8, True) * 2.0**16
    out = import_sources([shared_file(f"{WALK}/gnss_1730.ubx")])
    ions = out.messages("/gnss/iono")
    ints = [(tuple(round(a / 2.0**e) for a, e in zip(i.alpha, (-30, -27, -24, -24), strict=True)),
             tuple(round(b / 2.0**e) for b, e in zip(i.beta, (11, 14, 16, 16), strict=True)))
            for i in ions]
    assert ints == [((23, 3, -2, -2), (63, 4, -3, 5)), ((26, 2, -2, -1), (65, 3, -4, 7))]
    assert {i.source for i in ions} == {"cnav"}
    out.write(tmp_path / "walk.mcap")
    from recorders.mcap_io import Recording
    back = [x for _, _, x in Recording(tmp_path / "walk.mcap").read_messages(["/gnss/iono"])]
    assert back == ions

    from navscope.stages.spp import SppSettings, run_spp
    from recorders.importers import ImportOptions
    ref = import_sources([shared_file(f"{WALK}/gnss_1730_sf.pos")],
                         ImportOptions(geoid_height_m=GEOID_M)).columns("/truth/state")
    raw = out.messages("/gnss/raw")
    ephs = [e.ephemeris for e in out.messages("/gnss/ephemeris")]

    def up_error_m(**iono):
        r = run_spp(raw, ephs, SppSettings(signals="L1", **iono))
        ok = r.valid
        h = np.interp(r.stamp_ns[ok], ref["stamp_ns"], ref["height_m"])
        return r.height_m[ok] - h  # ≈ up at these 10 m horizontal offsets

    plain = up_error_m()
    corrected = up_error_m(iono_alpha=ions[-1].alpha, iono_beta=ions[-1].beta)
    assert plain.mean() > 5.0 and abs(corrected.mean()) < 0.6 * plain.mean()
    assert np.sqrt(np.mean(corrected**2)) < 0.6 * np.sqrt(np.mean(plain**2))


def test_cnav_and_lnav_orbits_agree(walk):
    _, res, _ = walk
    lnav, cnav = _split(res)
    week = res.raw[0].week
    for prn in (10, 23, 27, 32):  # both navigation messages decoded
        a = orbit.satellite_state(cnav[prn], week, LOG_TOW_S)
        b = orbit.satellite_state(lnav[prn], week, LOG_TOW_S)
        assert np.linalg.norm(a.pos_ecef_m - b.pos_ecef_m, axis=1).max() < 1.0  # 0.05-0.82 m
        # clocks: same polynomial fit, CNAV with ISC_L1C/A: differ by decimetres
        assert np.abs(C_MPS * (a.clock_bias_s - b.clock_bias_s)).max() < 0.5  # 0.05-0.23 m
    # without Ȧ and Δn0-dot PRN 23's CNAV orbit leaves the LNAV one by up to ~1 m in the log
    bare = dataclasses.replace(cnav[23], adot_mps=0.0, delta_n_dot_radps2=0.0)
    d = orbit.satellite_state(bare, week, LOG_TOW_S).pos_ecef_m - orbit.satellite_state(
        lnav[23], week, LOG_TOW_S).pos_ecef_m
    assert np.linalg.norm(d, axis=1).max() > 0.5


def test_new_satellites_orbits_match_their_lnav_subframes_2_and_3(walk):
    """PRNs 8, 18, 24 broadcast LNAV subframes 2 and 3 (same IODE) but no subframe 1: their
    orbit is an independent check of the CNAV orbit (the clock is checked by the residuals)."""
    _, res, records = walk
    _, cnav = _split(res)
    week = res.raw[0].week
    for prn in (8, 18, 24):
        sf = {}
        for g, sv, sig, w in records:
            if (g, sv, sig) == (0, prn, 0):
                bits = ubx.lnav_data_bits(w)
                if bits is not None and ubx.lnav_subframe_id(bits) in (2, 3):
                    sf[ubx.lnav_subframe_id(bits)] = ubx.decode_lnav_subframe(bits)
        s2, s3 = sf[2], sf[3]
        assert s2["iode"] == s3["iode"]
        orb = {k: v for k, v in {**s3, **s2}.items() if k in GpsEphemeris.__dataclass_fields__}
        lo = GpsEphemeris(prn=prn, week=week, toc_s=s2["toe_s"], af0_s=0.0, af1_sps=0.0,
                          af2_sps2=0.0, tgd_s=0.0, **orb)
        d = orbit.satellite_state(cnav[prn], week, LOG_TOW_S).pos_ecef_m - \
            orbit.satellite_state(lo, week, LOG_TOW_S).pos_ecef_m
        assert np.linalg.norm(d, axis=1).max() < 1.0  # measured 0.51, 0.07, 0.18 m


def _reference():
    path = shared_file(f"{WALK}/gnss_1730_sf.pos")
    tow, llh = [], []
    for line in path.read_text().splitlines():
        if line.startswith("%") or not line.strip():
            continue
        f = line.split()
        hh, mm, ss = f[1].split(":")
        tow.append(4 * 86400 + int(hh) * 3600 + int(mm) * 60 + float(ss))  # Thu 2025-08-28
        llh.append((float(f[2]), float(f[3]), float(f[4]) + GEOID_M))
    return np.array(tow), np.array(llh)


def test_new_satellites_pseudorange_residuals_at_the_rtk_reference(walk):
    """L1 C/A residuals (Klobuchar from CNAV type 30, Saastamoinen/Niell) of the CNAV-only
    satellites after removing the receiver clock estimated from the four LNAV satellites."""
    dec, res, _ = walk
    lnav, cnav = _split(res)
    m30 = dec.cnav.messages[(10, "5I")][30]
    tow, llh = _reference()
    week = res.raw[0].week
    resid: dict[int, list[float]] = {8: [], 18: [], 24: []}
    for raw in res.raw[::4]:
        k = int(np.argmin(np.abs(tow - raw.rcv_tow_s)))
        assert abs(tow[k] - raw.rcv_tow_s) < 0.01
        lat, lon = math.radians(llh[k, 0]), math.radians(llh[k, 1])
        user = geodetic_to_ecef(lat, lon, llh[k, 2])
        pr = {int(raw.prn[i]): float(raw.pseudorange_m[i]) for i in range(len(raw.prn))
              if raw.system[i] == ord("G") and raw.signal[i] == "1C"
              and np.isfinite(raw.pseudorange_m[i])}
        clk, got = 0.0, {}
        for _ in range(2):  # receiver time = rcv_tow - clock bias
            got = {}
            for prn, eph in [*lnav.items(), *((p, cnav[p]) for p in resid)]:
                if prn not in pr:
                    continue
                g = orbit.satellite_state_at_reception(eph, week, raw.rcv_tow_s - clk / C_MPS,
                                                       user)
                el, az = elevation_azimuth(g.state.pos_ecef_m, user)
                atm = float(tropo_delay_m(lat, llh[k, 2], el)) + C_MPS * float(
                    klobuchar_delay_s(lat, lon, el, az, raw.rcv_tow_s, m30["alpha"],
                                      m30["beta"]))
                got[prn] = pr[prn] - float(g.range_m) + C_MPS * float(g.state.clock_bias_s) - atm
            clk = float(np.median([got[p] for p in lnav if p in got]))
        for prn in resid:
            if prn in got:
                resid[prn].append(got[prn] - clk)
    for prn, r in resid.items():
        r = np.array(r)
        assert len(r) > 100
        # measured median / IQR: PRN 8 +0.0 / 5.1 m (23 deg elevation), 18 -3.0 / 1.6 m,
        # 24 -9.4 / 1.4 m; the LNAV satellites' own means spread from -7.5 to +3.4 m (Klobuchar
        # error, multipath while walking); a clock or orbit scale error would give km
        assert abs(np.median(r)) < 12.0, prn
        assert np.percentile(r, 75) - np.percentile(r, 25) < 8.0, prn


def test_pyubx2_sees_the_same_cnav_records(walk):
    """Independent framing: pyubx2's RXM-SFRBX parse gives the same GPS CNAV record count."""
    data = shared_file(f"{WALK}/gnss_1730.ubx").read_bytes()
    n, i = 0, data.find(b"\xb5\x62\x02\x13")
    while i >= 0:
        size = int.from_bytes(data[i + 4:i + 6], "little")
        try:
            msg = UBXReader.parse(data[i:i + 8 + size])
        except Exception:  # noqa: BLE001 - a false sync inside another frame
            msg = None
        if msg is not None and msg.gnssId == 0 and msg.sigId in gps_cnav.CNAV_SIGNALS:
            n += 1
        i = data.find(b"\xb5\x62\x02\x13", i + 4)
    assert n == 148
