"""Importers (recorders.importers) on real files in ../shared/data and on small synthetic ones."""

from __future__ import annotations

import datetime as dt
import glob

import numpy as np
import pytest

from recorders.importers import (
    Collected,
    ImporterError,
    ImportOptions,
    detect_file,
    import_sources,
)
from recorders.importers.base import gpst_unix_ns_to_utc_ns
from recorders.importers.csv_imu import fit_device_clock, header_columns, parse_columns
from recorders.importers.rinex_obs import read_bytes, read_rinex_obs
from recorders.importers.timetag import read_timetag
from recorders.mcap_io import Recording
from recorders.messages import DeviceRaw
from recorders.nmea import check_sentence
from tests.conftest import SHARED_DATA, shared_file

WALK = "rtklibexplorer-gnss-imu/walk_0827"


def _utc_ns(*args) -> int:
    return int(dt.datetime(*args, tzinfo=dt.UTC).timestamp()) * 1_000_000_000


def test_gpst_to_utc_uses_the_leap_seconds():
    gpst = _utc_ns(2025, 8, 28, 17, 30, 39) + 749_000_000  # a calendar read in GPST
    assert gpst_unix_ns_to_utc_ns(gpst) == gpst - 18_000_000_000
    assert gpst_unix_ns_to_utc_ns(_utc_ns(2010, 3, 5)) == _utc_ns(2010, 3, 5) - 15_000_000_000


def test_timetag_file():
    tag = read_timetag(shared_file(f"{WALK}/imu_1730.csv.tag"))
    assert tag.version == "EX"
    assert tag.start_gpst_unix_ns == _utc_ns(2025, 8, 28, 17, 30, 40) + 961_000_000
    assert len(tag.tick_ms) == 9560
    assert np.all(np.diff(tag.tick_ms) >= 0) and np.all(np.diff(tag.file_pos) >= 0)


def test_rtklib_imu_csv_through_its_tag():
    path = shared_file(f"{WALK}/imu_1730.csv")
    out = import_sources([path])
    imu = out.columns("/imu")
    # first line (starts mid-line) and last line (no line end) discarded: 20457 lines - 2
    assert len(imu["stamp_ns"]) == 20455
    assert any("first line discarded" in n for n in out.notes)
    assert any("last line has no line end" in n for n in out.notes)
    assert any("CR/LF" in n for n in out.notes)
    # units: g -> m/s^2 (hand-held, nearly level at the start), deg/s -> rad/s
    norm = np.linalg.norm(imu["accel_mps2"][:100], axis=1)
    assert 9.7 < np.median(norm) < 10.0
    assert np.abs(imu["gyro_radps"][:100]).max() < 0.05
    raw_first = [float(x) for x in path.read_text().splitlines()[1].split(",")]
    np.testing.assert_allclose(imu["accel_mps2"][0], np.array(raw_first[:3]) * 9.80665)
    np.testing.assert_allclose(imu["gyro_radps"][0], np.radians(raw_first[3:6]))
    # the author's converted file maps the same lines through the same tag (linear stretch
    # between the tag's first and last tick): our clock fit agrees within the tick jitter
    sf = np.loadtxt(shared_file(f"{WALK}/imu_1730_sf.csv"), delimiter=",", usecols=0)
    theirs = gpst_unix_ns_to_utc_ns(np.round(sf * 1e9).astype(np.int64))
    diff_ms = (imu["stamp_ns"] - theirs) / 1e6
    assert len(theirs) == len(diff_ms)
    assert np.abs(diff_ms).max() < 40.0 and abs(np.median(diff_ms)) < 25.0
    assert np.all(np.diff(imu["stamp_ns"]) > 0)


def test_device_clock_fit_recovers_rate_and_offset():
    rng = np.random.default_rng(1)
    dev = np.cumsum(rng.uniform(5, 7, 20000))
    rx = 12.0 + 1.00002 * (dev - dev[0])
    quantised = np.ceil(rx / 16.0) * 16.0 - 8.0  # host ticks every 16 ms, interval midpoint
    quantised[100] += 500.0  # a host stall
    a, b, sd = fit_device_clock(dev, quantised)
    assert abs(a - 12.0) < 0.5 and abs(b - 1.00002) < 5e-6 and sd < 6.0


def test_csv_with_a_column_mapping(tmp_path):
    path = tmp_path / "log.csv"
    t_ms = np.arange(0, 1000, 10)
    rows = [f"{i % 3},0,1,90,0,0,{t}" for i, t in enumerate(t_ms)]
    path.write_text("\n".join(rows) + "\n")
    opts = ImportOptions(columns="ax:m/s2,ay:m/s2,az:g,gx:deg/s,gy:rad/s,gz:rad/s,t:ms",
                         start_utc_ns=_utc_ns(2024, 1, 1))
    out = import_sources([path], opts)
    imu = out.columns("/imu")
    assert len(imu["stamp_ns"]) == 100
    assert imu["stamp_ns"][0] == _utc_ns(2024, 1, 1)
    assert imu["stamp_ns"][-1] - imu["stamp_ns"][0] == 990_000_000
    np.testing.assert_allclose(imu["accel_mps2"][1], [1.0, 0.0, 9.80665])
    np.testing.assert_allclose(imu["gyro_radps"][0], [np.pi / 2, 0.0, 0.0])
    with pytest.raises(ImporterError, match="unknown unit"):
        parse_columns("ax:furlong,ay:g,az:g,gx:deg/s,gy:deg/s,gz:deg/s,t:ms")
    with pytest.raises(ImporterError, match="needs t"):
        parse_columns("ax:g,ay:g,az:g,gx:deg/s,gy:deg/s,gz:deg/s")
    with pytest.raises(ImporterError, match="unknown column"):
        parse_columns("qq:g")


def test_header_names():
    cols = header_columns(["Time (s)", "Gyroscope X (deg/s)", "Gyroscope Y (deg/s)",
                           "Gyroscope Z (deg/s)", "acc_x [m/s^2]", "acc_y [m/s^2]",
                           "acc_z [m/s^2]", "temp"])
    assert cols == [("t", "s"), ("gx", "deg/s"), ("gy", "deg/s"), ("gz", "deg/s"),
                    ("ax", "m/s2"), ("ay", "m/s2"), ("az", "m/s2"), ("-", "")]
    assert header_columns(["a", "b"]) is None


def test_xio_fusion_csv():
    out = import_sources([shared_file("xio-fusion/sensor_data.csv")])
    imu, mag = out.columns("/imu"), out.columns("/imu/mag")
    assert len(imu["stamp_ns"]) == len(mag["stamp_ns"]) == 13514
    assert imu["stamp_ns"][0] == 0  # relative time: the Unix epoch unless --start
    assert abs((imu["stamp_ns"][-1] - imu["stamp_ns"][0]) / 1e9 - 135.33) < 0.01
    np.testing.assert_allclose(mag["field_T"][0], [15.3017e-6, 0.4328527e-6, -41.06483e-6])
    np.testing.assert_allclose(imu["accel_mps2"][0, 2], 0.9970807 * 9.80665)


def test_rtklib_pos_reference(tmp_path):
    path = shared_file(f"{WALK}/gnss_1730_sf.pos")
    plain = import_sources([path]).columns("/truth/state")
    out = import_sources([path], ImportOptions(geoid_height_m=-21.387))
    truth = out.columns("/truth/state")
    assert len(truth["stamp_ns"]) == 536
    # 2025/08/28 17:30:39.749 GPST = 17:30:21.749 UTC
    assert truth["stamp_ns"][0] == _utc_ns(2025, 8, 28, 17, 30, 21) + 749_000_000
    np.testing.assert_allclose(plain["height_m"][0], 1601.435)
    np.testing.assert_allclose(truth["height_m"] - plain["height_m"], -21.387)
    np.testing.assert_allclose(truth["pos_enu_m"][0], 0.0, atol=1e-9)
    assert np.isnan(truth["quat_wxyz_frd2ned"]).all()
    events = out.messages("/truth/events")
    assert any("fix -> float" in e.text for e in events)
    assert any("fix 349, float 187" in n for n in out.notes)
    # week/tow time, ECEF positions, UTC time system
    lines = ["%  GPST          x-ecef(m)      y-ecef(m)      z-ecef(m)   Q  ns",
             "2380 408600.000 -1288398.0 -4720296.0 4080260.0 1 9",
             "2380 408601.000 -1288398.0 -4720296.0 4080261.0 2 9"]
    p2 = tmp_path / "x.pos"
    p2.write_text("\n".join(lines) + "\n")
    t2 = import_sources([p2]).columns("/truth/state")
    assert t2["stamp_ns"][1] - t2["stamp_ns"][0] == 1_000_000_000
    assert abs(t2["lat_deg"][0] - 40.0) < 0.1
    p3 = tmp_path / "u.pos"
    p3.write_text("%  UTC                   latitude(deg) longitude(deg)  height(m)   Q  ns\n"
                  "2024/01/01 00:00:00.000   45.0  5.0  100.0  5  7\n")
    assert import_sources([p3]).columns("/truth/state")["stamp_ns"][0] == _utc_ns(2024, 1, 1)


def test_rinex2_observations():
    text = read_bytes(shared_file("georinex/data/demo.10o")).decode()
    obs = read_rinex_obs(text)
    assert obs.version == 2.11 and obs.time_system == "GPS" and len(obs.epochs) == 2
    ep = obs.epochs[0]
    # 2010-03-05 00:00:00 GPST, 15 leap seconds
    assert ep.stamp_ns == _utc_ns(2010, 3, 5) - 15_000_000_000
    assert ep.week == 1573 and ep.rcv_tow_s == 5 * 86400.0
    g13 = (ep.system == ord("G")) & (ep.prn == 13)
    rows = {s: i for i, s in enumerate(ep.signal) if g13[i]}
    assert set(rows) == {"1C", "1P", "2P"}
    assert ep.pseudorange_m[rows["1C"]] == 23095483.463
    assert ep.carrier_phase_cycles[rows["1C"]] == 121367582.205
    assert ep.cn0_dbhz[rows["1C"]] == 42.0
    assert ep.pseudorange_m[rows["2P"]] == 23095481.949
    assert ep.carrier_phase_cycles[rows["2P"]] == 94572134.492
    assert ep.pseudorange_m[rows["1P"]] == 23095489.677
    assert len(set(zip(ep.system.tolist(), ep.prn.tolist(), strict=True))) == 14


def test_rinex3_observations_android():
    out = import_sources([shared_file("gnss_lib_py/unit_test/android/rinex_obs/pixel6.23o")])
    raw = out.messages("/gnss/raw")
    assert len(raw) == 48
    ep = raw[0]
    assert len(set(zip(ep.system.tolist(), ep.prn.tolist(), strict=True))) == 19
    i = next(k for k in range(len(ep.prn)) if ep.system[k] == ord("G") and ep.prn[k] == 4)
    assert ep.signal[i] == "1C"
    assert ep.pseudorange_m[i] == 23440243.757
    assert ep.carrier_phase_cycles[i] == 150559.526
    assert ep.doppler_hz[i] == -3537.656 and ep.cn0_dbhz[i] == 29.972
    # 2023 11 07 23:43:15.0002755 GPST -> UTC (18 s)
    assert ep.stamp_ns == _utc_ns(2023, 11, 7, 23, 42, 57) + 275_500


@pytest.mark.parametrize("name,epochs", [
    ("14601736.18o", 3), ("demo3.10o", 2), ("ab430140.18o.zip", 9),
    ("ABMF00GLP_R_20181330000_01D_30S_MO.zip", 3), ("default_time_system2.10o", 1),
    ("junk_time_obs3.10o", 2), ("badtime.10o", 0), ("blank.10o", 0)])
def test_rinex_obs_variants_never_crash(name, epochs):
    obs = read_rinex_obs(read_bytes(shared_file(f"georinex/data/{name}")).decode("ascii",
                                                                                  "replace"))
    assert len(obs.epochs) == epochs


def test_rinex_obs_time_systems():
    glo = read_rinex_obs(read_bytes(shared_file("georinex/data/default_time_system2.10o"))
                         .decode())
    gps = read_rinex_obs(read_bytes(shared_file("georinex/data/minimal2.10o")).decode())
    assert glo.time_system == "GLO" and gps.time_system == "GPS"
    # same calendar epoch: GLONASS time is UTC + 3 h, GPS time is UTC + 15 s (2010)
    assert gps.epochs[0].stamp_ns - glo.epochs[0].stamp_ns == 3 * 3600 * 10**9 - 15 * 10**9


def test_rinex_nav_and_compressed_files():
    out = import_sources([shared_file("georinex/data/brdc2420.18n.gz")])
    eph = out.messages("/gnss/ephemeris")
    assert len(eph) == 44
    e = eph[0]
    # stamped at the start of the fit interval (toe - fit/2)
    from estimators.gnss.time import gps_to_utc_ns
    assert e.stamp_ns == gps_to_utc_ns(e.ephemeris.week,
                                       e.ephemeris.toe_s - e.ephemeris.fit_interval_h * 1800)
    # the header's ION ALPHA / ION BETA become /gnss/iono at the first ephemeris
    (ion,) = out.messages("/gnss/iono")
    assert ion.alpha == (6.5193e-09, 1.4901e-08, -5.9605e-08, -1.1921e-07)
    assert ion.beta == (7.7824e+04, 3.2768e+04, -6.5536e+04, -1.9661e+05)
    assert ion.source == "rinex" and ion.stamp_ns == min(m.stamp_ns for m in eph)
    # a navigation file without GPS Klobuchar terms (other systems' only) says so
    bare = import_sources([shared_file(
        "gnss_lib_py/unit_test/rinex/nav/BRDM00DLR_S_20230730000_01D_MN_no_gps_iono.rnx")])
    assert bare.messages("/gnss/ephemeris") and not bare.messages("/gnss/iono")
    assert any("no GPS Klobuchar α/β" in n for n in bare.notes)


def test_hatanaka_and_unix_compress_are_kept_raw():
    for name in ("P43300USA_R_20190012056_17M_15S_MO.crx", "ac660270.18o.Z"):
        path = shared_file(f"georinex/data/{name}")
        out = import_sources([path])
        (topic,) = out.counts()
        assert topic.startswith("/device/") and topic.endswith("/raw")
        assert b"".join(m.data for m in out.messages(topic)) == path.read_bytes()
        assert "not supported" in out.notes[-1]


@pytest.mark.parametrize("rel,fmt", [
    (f"{WALK}/gnss_1730.ubx", "ubx"), (f"{WALK}/gnss_1730_sf.pos", "rtklib-pos"),
    (f"{WALK}/imu_1730.csv", "csv-imu"), (f"{WALK}/imu_1730.csv.tag", "timetag"),
    ("xio-fusion/sensor_data.csv", "csv-imu"), ("opensim-xsens/MT_012005D6_031.mtb", "mtb"),
    ("opensim-xsens/MT46_01-000_00B42D4D.txt", "mtmanager"),
    ("georinex/data/demo.10o", "rinex"), ("georinex/data/brdc2420.18n.gz", "rinex"),
    ("gpsd/daemon/triton400.log", "nmea"), ("gpsd/daemon/ublox-neo-m8l.log", "ubx"),
    ("gnss_lib_py/unit_test/android/nmea/pixel6.nmea", "nmea"),
    ("gpsd/daemon/trimble-lassen_iq.log", "raw"), ("gpsd/daemon/bu303b-nofix.log", "raw"),
])
def test_detection(rel, fmt):
    assert detect_file(shared_file(rel)).format == fmt


def test_sirf_and_tsip_logs_are_kept_raw():
    for name, proto in (("bu303b-nofix.log", "SiRF"), ("trimble-lassen_iq.log", "TSIP")):
        path = shared_file(f"gpsd/daemon/{name}")
        out = import_sources([path])
        (topic,) = out.counts()
        assert topic == f"/device/{path.stem.replace('-', '_')}/raw"
        msgs = out.messages(topic)
        assert all(isinstance(m, DeviceRaw) for m in msgs)
        assert b"".join(m.data for m in msgs) == path.read_bytes()
        assert proto in out.notes[-1]


def test_every_gpsd_log_is_handled():
    logs = sorted(glob.glob(str(SHARED_DATA / "gpsd" / "daemon" / "*.log")))
    if not logs:
        pytest.skip("real data not available: ../shared/data/gpsd (needs ../shared)")
    kinds = {}
    for log in logs:
        out = import_sources([log])
        assert out.total() > 0
        kinds[out.sources[0].format] = kinds.get(out.sources[0].format, 0) + 1
    assert kinds.get("nmea", 0) >= 50 and kinds.get("ubx", 0) >= 10 and kinds.get("raw", 0) >= 15


def test_gpsd_nmea_fix_counts_and_date():
    # triton400: one fix per distinct GGA/RMC/GLL time; the log header dates it 2013-03-31
    path = shared_file("gpsd/daemon/triton400.log")
    out = import_sources([path])
    fixes = out.messages("/gps/fix")
    times = set()
    for line in path.read_text(errors="replace").splitlines():
        f = line.split(",")
        if not line.startswith("$") or check_sentence(line.strip()) is not True:
            continue
        t = f[1] if f[0] in ("$GPGGA", "$GPRMC") else f[5] if f[0] == "$GPGLL" else ""
        if t:
            times.add(round(float(t), 2))
    assert len(fixes) == len(times) > 0
    day = dt.datetime.fromtimestamp(fixes[0].stamp_ns / 1e9, dt.UTC).date()
    assert day.year == 2013


def test_pyubx2_bad_frames_are_skipped_good_ones_kept():
    out = import_sources([shared_file("pyubx2/tests/pygpsdata-MIXED3BADCK.log")])
    assert out.counts()["/gps/fix"] == 1
    assert "bad UBX checksums" in out.notes[-1]
    out = import_sources([shared_file("pyubx2/tests/pygpsdata-BADEOF1.log")])
    assert out.counts().get("/gps/fix", 0) == 1
    out = import_sources([shared_file("pyubx2/tests/pygpsdata-RXMRAWX.log")])
    assert out.counts() == {"/gnss/raw": 14}


def test_mt_manager_exports_of_one_trial_stay_apart_and_aligned():
    a = shared_file("opensim-xsens/MT_012005D6_031-000_00B421AF.txt")
    b = shared_file("opensim-xsens/MT_012005D6_031-000_00B42263.txt")
    out = import_sources([a, b])
    counts = out.counts()
    assert counts["/imu"] == 3369 and counts["/imu/mag"] == 3369
    assert counts["/imu_00B42263"] >= 3368
    counter = {}
    for p in (a, b):  # these exports have no SampleTimeFine: PacketCounter at 100 Hz
        for line in p.read_text().splitlines():
            if line and not line.startswith("//") and not line.startswith("PacketCounter"):
                counter[p] = int(line.split("\t")[0])
                break
    t_a, t_b = out.columns("/imu")["stamp_ns"][0], out.columns("/imu_00B42263")["stamp_ns"][0]
    assert counter[a] != counter[b]
    assert t_b - t_a == (counter[b] - counter[a]) * 10_000_000


def test_mtb_log_per_device_topics():
    out = import_sources([shared_file("opensim-xsens/MT_012005D6_031.mtb")])
    counts = out.counts()
    mags = [t for t in counts if t.endswith("/mag")]
    assert len(mags) == 5
    assert all(3360 <= counts[t] <= 3380 for t in mags)


def test_directory_planning_skips_derived_and_non_data(tmp_path):
    (tmp_path / "README.md").write_text("hello")
    (tmp_path / "empty.bin").write_bytes(b"")
    with pytest.raises(ImporterError, match="nothing to import"):
        import_sources([tmp_path])
    (tmp_path / "blob.bin").write_bytes(bytes(range(256)) * 4)
    out = import_sources([tmp_path])
    assert list(out.counts()) == ["/device/blob/raw"]
    assert any("README.md: not a data file" in n for n in out.notes)


def test_errors(tmp_path):
    with pytest.raises(ImporterError, match="no such file"):
        import_sources([tmp_path / "missing.ubx"])
    with pytest.raises(ImporterError, match="unknown format"):
        import_sources([tmp_path], ImportOptions(format="sirf"))
    with pytest.raises(ImporterError, match="unknown preset"):
        import_sources([tmp_path], ImportOptions(preset="nope"))
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2\n3,4\n")
    with pytest.raises(ImporterError, match="no IMU header"):
        import_sources([bad], ImportOptions(format="csv-imu"))


def test_write_is_atomic_and_never_overwrites(tmp_path):
    out = Collected()
    out.begin(tmp_path / "x", "raw")
    out.add("/device/x/raw", [DeviceRaw(5, b"abc"), DeviceRaw(3, b"def")])
    path = tmp_path / "o.mcap"
    out.write(path)
    with pytest.raises(ImporterError, match="exists"):
        out.write(path)
    assert [m[2].data for m in Recording(path).read_messages()] == [b"def", b"abc"]
    assert not list(tmp_path.glob(".*.part"))
