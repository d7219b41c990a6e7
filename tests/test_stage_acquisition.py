"""Replay stage ``acquisition``: /gnss/if blocks (ci8, 10 ms each) written to MCAP, replayed with
``navscope replay``, the .rrd read back: search tensors, metrics and /events detections."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.gnss.if_signal import SatelliteSignal, encode_if, synthesize_if
from navscope.checks import RrdData
from navscope.cli import main
from navscope.source import load, open_recording
from recorders import messages as msg
from recorders.mcap_io import RecordingWriter

T0_NS = 1_700_000_000_000_000_000
FS = 2.046e6


def _write_if(path, sats, duration_ms=40, block_ms=10, seed=5, fmt="ci8"):
    x = synthesize_if(sats, FS, int(duration_ms * 2046), np.random.default_rng(seed))
    n = int(block_ms * 2046)
    with RecordingWriter(path) as w:
        for k in range(0, x.size, n):
            w.write("/gnss/if", msg.GnssIf(T0_NS + int(round(k / FS * 1e9)), FS, 0.0, fmt,
                                           encode_if(x[k:k + n], fmt)))


def test_replay_acquires_if_blocks(tmp_path):
    mcap = tmp_path / "if.mcap"
    sats = [SatelliteSignal(prn=7, cn0_dbhz=44.0, code_phase_samples=300.0, doppler_hz=-2250.0),
            SatelliteSignal(prn=19, cn0_dbhz=42.0, code_phase_samples=1500.0, doppler_hz=1300.0)]
    _write_if(mcap, sats)
    rrd = tmp_path / "out.rrd"
    # 5 × 1 ms non-coherent windows spanning two 10-ms messages; two windows
    rc = main(["replay", str(mcap), "--headless", "--save", str(rrd),
               "--set", "acquisition.prns=[3, 7, 19]", "--set", "acquisition.noncoherent=5",
               "--set", "acquisition.doppler_span_hz=5000.0", "--set",
               "acquisition.max_blocks=2"])
    assert rc == 0
    data = RrdData(rrd)
    assert data.series("/metrics/acquisition/searches").values[-1] == 2
    assert data.series("/metrics/acquisition/detected").values[-1] == 2
    assert data.series("/metrics/acquisition/prn07/detected").values[-1] == 1.0
    assert data.series("/metrics/acquisition/prn03/detected").values[-1] == 0.0
    assert data.series("/metrics/acquisition/prn19/doppler_hz").values[-1] == pytest.approx(
        1300.0, abs=30.0)
    assert data.series("/metrics/acquisition/prn07/code_phase_chips").values[-1] == \
        pytest.approx(150.0, abs=0.5)
    # one search per window, stamped at its first sample: 0 and 5 ms after the first message
    prof = data.series("/acquisition/prn07/doppler_profile")
    assert sorted(set(prof.t_ns - T0_NS)) == [0, 5_000_000]
    levels = data.text_levels("/events")
    assert levels and set(levels) == {"INFO"}  # detections (rows at one time are merged)


def test_stage_settings_are_checked(tmp_path):
    mcap = tmp_path / "if.mcap"
    _write_if(mcap, [], duration_ms=10)
    rc = main(["replay", str(mcap), "--headless", "--save", str(tmp_path / "x.rrd"),
               "--set", "acquisition.coherent_ms=30"])
    assert rc != 0


# --- issue 9: aided vs unaided search on the `acquisition` scenario (warm start) -------------
AIDED_OFF = ["sensors", "gps", "truth", "baro", "receiver", "attitude_metrics", "pns_metrics",
             "hybrid", "vehicle"]


@pytest.fixture(scope="module")
def aided_run(tmp_path_factory):
    """The seeded `acquisition` scenario (walking, 2 s of IF at 30 s) replayed with the
    aiding stage: PRNs 10/11 are the cross-correlation pair (45 and 22 dB-Hz, same Doppler)."""
    d = tmp_path_factory.mktemp("aided")
    rec, out = d / "acq.mcap", d / "acq.rrd"
    assert main(["simulate", "acquisition", "-o", str(rec), "--seed", "1",
                 "--duration", "34"]) == 0
    args = ["replay", str(rec), "--headless", "--save", str(out)]
    for name in AIDED_OFF:
        args += ["--set", f"{name}.enabled=false"]
    blk = load(open_recording(rec), topics=["/truth/if", "/gnss/raw"])
    tif = blk.messages["/truth/if"][0]
    weak = int(tif.prn[np.argmin(np.abs(tif.cn0_dbhz - 22.0))])
    strong = int(tif.prn[np.argmax(tif.cn0_dbhz)])
    raw = [r for r in blk.messages["/gnss/raw"] if r.stamp_ns <= tif.stamp_ns][-1]
    absent = min({int(p) for p in raw.prn} - {int(p) for p in tif.prn})  # visible, no signal
    prns = sorted({weak, strong, absent})
    assert main(args + ["--set", f"acquisition.prns={prns}"]) == 0
    return RrdData(out), tif, weak, absent


def test_aided_search_on_walking_scenario(aided_run):
    data, tif, weak, absent = aided_run

    def m(name):
        return float(data.series(f"/metrics/aiding/{name}").values[-1])

    assert m("warm_start") == 1.0
    # 20 ms x 40, bins of 25 Hz: ±(250 + 5 + ~1) Hz -> 21 bins, ±(6 + 5 + ~1) Hz -> 1 bin
    assert m("cell_reduction_factor") >= 8.0
    assert m("cells_unaided") == 21 * m("cells_aided")
    assert m("detection_agreement") == 1.0
    assert m(f"prn{weak:02d}/detected_aided") == 1.0
    assert m(f"prn{weak:02d}/detected_unaided") == 1.0
    assert m(f"prn{absent:02d}/detected_aided") == 0.0
    # the 22 dB-Hz satellite at its true code phase (mid-dwell: + code Doppler over 410 ms)
    k = int(np.flatnonzero(tif.prn == weak)[0])
    f_total = tif.doppler_sat_hz[k] + tif.doppler_user_hz[k] + tif.doppler_rx_clock_hz[k]
    chips = tif.code_phase_chips[k] - f_total / 1575.42e6 * 1.023e6 * 0.41
    for tag in ("aided", "unaided"):
        got = m(f"prn{weak:02d}/code_phase_chips_{tag}")
        assert abs((got - chips + 511.5) % 1023 - 511.5) <= 1.0
        assert abs(m(f"prn{weak:02d}/doppler_hz_{tag}") - f_total) <= 25.0


def test_aided_search_scored_against_truth(aided_run):
    """Both searches scored on /truth/if: the target is the 22 dB-Hz satellite, both detect it
    at its code phase; the visible satellite with no signal is correctly not detected."""
    data, tif, weak, absent = aided_run

    def m(name):
        return float(data.series(f"/metrics/aiding/{name}").values[-1])

    assert m("target_prn") == weak and m("target_cn0_dbhz") == pytest.approx(22.0, abs=0.5)
    assert m("target_detection_agreement") == 1.0
    for tag in ("aided", "unaided"):
        assert m(f"prn{weak:02d}/correct_{tag}") == 1.0
        assert m(f"prn{absent:02d}/correct_{tag}") == 1.0
        assert m(f"correct_{tag}") == 3.0
        # the aided grid is 21x smaller: a lower threshold for the same grid false-alarm rate
        assert m(f"prn{weak:02d}/metric_{tag}") > m(f"prn{weak:02d}/threshold_{tag}")
    assert m(f"prn{absent:02d}/signal_present") == 0.0
    assert m(f"prn{weak:02d}/signal_present") == 1.0
    assert m(f"prn{weak:02d}/threshold_aided") < m(f"prn{weak:02d}/threshold_unaided")
    assert m("disagreements_aided_wrong") == 0.0 and m("disagreements_aided_right") == 0.0
