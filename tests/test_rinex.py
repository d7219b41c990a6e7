"""RINEX 2/3 GPS nav reader, SP3 reader and the ephemeris JSON export."""

import gzip
from pathlib import Path

import numpy as np
import pytest

from recorders.rinex import (
    RinexError,
    export_ephemeris_json,
    read_ephemeris_json,
    read_rinex_nav,
    read_sp3,
)
from tests.conftest import shared_file

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "gps_ephemeris.json"


def test_rinex2_first_record_fields():
    nav = read_rinex_nav(shared_file("gnss_lib_py/unit_test/rinex/nav/brdc1180.21n"))
    assert len(nav.ephemerides) == 105 and nav.skipped_records == 0
    assert len({e.prn for e in nav.ephemerides}) == 32
    assert nav.iono_alpha == pytest.approx((0.9313e-08, 0.1490e-07, -0.5960e-07, -0.1192e-06))
    assert nav.iono_beta == pytest.approx((0.8806e05, 0.4915e05, -0.1311e06, -0.3277e06))
    assert nav.leap_seconds == 18
    e = next(x for x in nav.ephemerides if x.prn == 6 and x.toe_s == 323984.0)
    assert e.week == 2155 and e.toc_s == 3 * 86400 + 17 * 3600 + 59 * 60 + 44
    assert e.af0_s == pytest.approx(0.109337270260e-04)
    assert e.af1_sps == pytest.approx(0.329691829393e-11)
    assert e.crs_m == pytest.approx(-96.875) and e.iode == 31 and e.iodc == 31
    assert e.sqrt_a_sqrtm == pytest.approx(5153.75527)
    assert e.omega_rad == pytest.approx(-0.983603167134)
    assert e.tgd_s == pytest.approx(0.419095158577e-08) and e.ura_m == 2.0
    assert e.fit_interval_h == 4.0 and e.health == 0


def test_rinex3_mixed_keeps_gps_only():
    nav = read_rinex_nav(shared_file("georinex/data/demo_nav3.17n"))
    assert nav.version == pytest.approx(3.02)
    assert nav.iono_alpha == pytest.approx((1.1176e-08, -1.4901e-08, -5.9605e-08, 1.1921e-07))
    assert len(nav.ephemerides) == 4
    mixed = read_rinex_nav(shared_file("gnss_lib_py/unit_test/rinex/nav/"
                                       "BRDM00DLR_S_20230730000_01D_MN.rnx"))
    text = Path(shared_file("gnss_lib_py/unit_test/rinex/nav/"
                            "BRDM00DLR_S_20230730000_01D_MN.rnx")).read_text()
    body = text.split("END OF HEADER", 1)[1].splitlines()
    assert len(mixed.ephemerides) == sum(1 for ln in body if ln.startswith("G"))
    assert all(1 <= e.prn <= 32 for e in mixed.ephemerides)


def test_gzip_transparent(tmp_path):
    src = shared_file("gnss_lib_py/unit_test/rinex/nav/brdc1180.21n")
    gz = tmp_path / "nav.rnx"  # no .gz suffix on purpose: detection by magic bytes
    gz.write_bytes(gzip.compress(Path(src).read_bytes()))
    assert read_rinex_nav(gz).ephemerides == read_rinex_nav(src).ephemerides
    assert len(read_rinex_nav(shared_file("georinex/data/brdc2420.18n.gz")).ephemerides) == 44


def test_blank_truncated_and_bad_files(tmp_path):
    assert read_rinex_nav(shared_file("georinex/data/blank.10n")).ephemerides == []
    with pytest.raises(RinexError):
        read_rinex_nav(shared_file("georinex/data/blank1st.10n"))
    lines = Path(shared_file("gnss_lib_py/unit_test/rinex/nav/brdc1180.21n")).read_text()
    cut = tmp_path / "cut.21n"
    cut.write_text("\n".join(lines.splitlines()[:-5]) + "\n")  # last record loses 5 lines
    nav = read_rinex_nav(cut)
    assert len(nav.ephemerides) == 104 and nav.skipped_records == 1
    obs = tmp_path / "x.21o"
    obs.write_text("     3.04           OBSERVATION DATA    M" + " " * 19
                   + "RINEX VERSION / TYPE\n" + " " * 60 + "END OF HEADER\n")
    with pytest.raises(RinexError):
        read_rinex_nav(obs)


def test_sp3_reader_units_and_versions():
    sp3 = read_sp3(shared_file("gnss_lib_py/unit_test/sp3/grg21553.sp3"))
    assert sp3.pos_ecef_m.shape == (55, 51, 3) and sp3.time_system == "GPS"
    j = sp3.index("G01")
    assert sp3.week[0] == 2155 and sp3.tow_s[0] == 3 * 86400 + 18 * 3600
    assert np.all(np.isfinite(sp3.pos_ecef_m[:, j]))
    r = np.linalg.norm(sp3.pos_ecef_m[:, j], axis=1)
    assert np.all((r > 2.5e7) & (r < 2.8e7))
    a = read_sp3(shared_file("georinex/data/example1.sp3a"))
    assert "G01" in a.sat_ids
    np.testing.assert_allclose(a.pos_ecef_m[0, a.index("G01")],
                               [16258524.750, -3529015.750, -20611427.050])
    assert a.clock_s[0, a.index("G01")] == pytest.approx(-62.540600e-6)
    gz = read_sp3(shared_file("georinex/data/example1.sp3a.gz"))
    np.testing.assert_array_equal(gz.pos_ecef_m, a.pos_ecef_m)
    t = read_sp3(shared_file("georinex/data/truncated.sp3"))
    assert t.pos_ecef_m.shape[0] >= 1


def test_json_round_trip(tmp_path):
    src = shared_file("gnss_lib_py/unit_test/rinex/nav/brdc1180.21n")
    out = tmp_path / "e.json"
    assert export_ephemeris_json(src, out) == 105
    nav, back = read_rinex_nav(src), read_ephemeris_json(out)
    assert back.ephemerides == nav.ephemerides
    assert back.iono_alpha == nav.iono_alpha and back.iono_beta == nav.iono_beta
    # the shipped dataset is exactly what the documented command regenerates
    assert out.read_text() == DATASET.read_text()


def test_shipped_dataset_loads_without_shared(tmp_path):
    nav = read_ephemeris_json(DATASET)
    assert len(nav.ephemerides) == 105 and nav.iono_alpha is not None
    bad = tmp_path / "other.json"
    bad.write_text('{"format": "something-else", "ephemerides": []}')
    with pytest.raises(RinexError):
        read_ephemeris_json(bad)
