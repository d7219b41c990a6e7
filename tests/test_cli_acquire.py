"""``navscope acquire`` end to end on temporary files: table, JSON contract, .rrd, errors."""

import json

import numpy as np
import pytest

from estimators.gnss.if_signal import SatelliteSignal, encode_if, synthesize_if
from navscope.cli import main

FS = 2.046e6


@pytest.fixture(scope="module")
def iffile(tmp_path_factory):
    rng = np.random.default_rng(21)
    sats = [SatelliteSignal(prn=7, cn0_dbhz=50.0, code_phase_samples=1234, doppler_hz=-3200.0)]
    x = synthesize_if(sats, FS, 12 * 2046, rng)
    d = tmp_path_factory.mktemp("if")
    (d / "x.cf32").write_bytes(encode_if(x, "cf32"))
    (d / "x.ci8").write_bytes(encode_if(x, "ci8", int8_scale=20))
    return d


@pytest.mark.parametrize("fmt", ["cf32", "ci8"])
def test_acquire_json_contract(iffile, tmp_path, capsys, fmt):
    out = tmp_path / "r.json"
    rc = main(["acquire", str(iffile / f"x.{fmt}"), "--format", fmt, "--sample-rate", "2.046e6",
               "--prn", "7", "8", "--noncoherent", "2", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "PRN" in text and "1 of 2 PRNs detected (7)" in text
    data = json.loads(out.read_text())
    assert [d["prn"] for d in data] == [7, 8]
    for d in data:
        for key in ("prn", "detected", "code_phase_samples", "code_phase_chips", "doppler_hz",
                    "metric", "threshold", "cn0_dbhz"):
            assert key in d
    r7 = data[0]
    assert r7["detected"] is True and data[1]["detected"] is False
    assert r7["code_phase_samples"] == 1234 and r7["code_phase_chips"] == pytest.approx(617)
    assert r7["doppler_hz"] == pytest.approx(-3200, abs=25)
    # estimate from the peak: biased low by the code-phase quantisation (2 samples/chip) and a
    # navigation-bit edge inside a 1-ms block (bits change on code epochs, here at lag 1234)
    assert 44.0 < r7["cn0_dbhz"] < 51.0


def test_offset_shifts_code_phase(iffile, tmp_path):
    out = tmp_path / "r.json"
    assert main(["acquire", str(iffile / "x.cf32"), "--sample-rate", "2046000", "--prn", "7",
                 "--offset-ms", "0.5", "--json", str(out)]) == 0
    # 0.5 ms = 1023 samples later: the code start is 1023 samples earlier (mod 2046)
    assert json.loads(out.read_text())[0]["code_phase_samples"] == (1234 - 1023) % 2046


def test_save_rrd(iffile, tmp_path):
    import rerun as rr

    rrd = tmp_path / "a.rrd"
    assert main(["acquire", str(iffile / "x.cf32"), "--sample-rate", "2.046e6", "--prn", "7",
                 "12", "--doppler-span", "5000", "--save", str(rrd)]) == 0
    assert rrd.stat().st_size > 10_000
    store = rr.chunk.RrdReader(str(rrd)).stream().collect()
    paths = {str(e) for e in store.schema().entity_paths()} if hasattr(store, "schema") else None
    if paths is not None:
        assert "/acquisition/prn07/search" in paths
        assert "/acquisition/cn0_dbhz" in paths


@pytest.mark.parametrize("argv,needle", [
    (["--prn", "40"], "--prn"),
    (["--coherent-ms", "25"], "--coherent-ms"),
    (["--noncoherent", "50"], "needed"),
    (["--pfa", "2"], "--pfa"),
    (["--doppler-step", "0"], "--doppler-step"),
    (["--sample-rate", "1e5"], "--sample-rate"),
    (["--offset-ms", "11.9"], "needed"),
])
def test_bad_input_one_line(iffile, capsys, argv, needle):
    rc = main(["acquire", str(iffile / "x.cf32"), "--sample-rate", "2.046e6", *argv])
    err = capsys.readouterr().err.strip()
    assert rc != 0
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


def test_missing_file_and_bad_number(tmp_path, capsys):
    assert main(["acquire", str(tmp_path / "none.bin")]) != 0
    assert "no such IF file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["acquire", str(tmp_path / "none.bin"), "--sample-rate", "four"])
    assert exc.value.code != 0
