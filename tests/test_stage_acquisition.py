"""Replay stage ``acquisition``: /gnss/if blocks (ci8, 10 ms each) written to MCAP, replayed with
``navscope replay``, the .rrd read back: search tensors, metrics and /events detections."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.gnss.if_signal import SatelliteSignal, encode_if, synthesize_if
from navscope.checks import RrdData
from navscope.cli import main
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
