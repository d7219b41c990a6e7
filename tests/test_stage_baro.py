"""Stage ``baro`` on the seeded ``indoor-walk``: calibration against the first minute of AGPS
heights, height error, floor-change events, logged entities."""

from __future__ import annotations

import numpy as np
import pytest

from navscope.cli import main as cli
from navscope.pipeline import Pipeline
from navscope.source import load, open_recording
from navscope.stages.baro import BaroStage
from tests.stage_sink import CaptureSink, run_stages


@pytest.fixture(scope="module")
def indoor(tmp_path_factory):
    out = tmp_path_factory.mktemp("baro") / "indoor.mcap"
    cli(["simulate", "indoor-walk", "-o", str(out), "--seed", "0"])
    return out


def test_indoor_walk_heights_and_floor_change(indoor):
    sink = run_stages(indoor, [BaroStage])
    m = sink.metrics
    assert m["/metrics/baro/height_p95_m"] <= 3.0
    assert m["/metrics/baro/floor_changes_detected"] >= 1
    assert m["/metrics/baro/floor_changes_detected"] == m["/metrics/baro/floor_changes_true"]
    floors = sink.events("floor")
    assert floors and all(e.startswith("baro: floor change") for e in floors)
    assert sink.events("calibrated against GPS heights")
    t, h, names = sink.series["/baro/height_m"]
    assert names == ["raw", "filtered"] and h.shape[1] == 2
    # the 5 s moving average is much smoother than the raw height
    assert np.nanstd(np.diff(h[:, 1])) < 0.2 * np.nanstd(np.diff(h[:, 0]))
    assert "/baro/vertical_speed_mps" in sink.series and "/baro/bias_m" in sink.series


def test_differential_heights_without_gps(indoor):
    block = load(open_recording(indoor))
    del block.columns["/gps/fix"]
    sink = CaptureSink()
    Pipeline([BaroStage], {}).run([block], sink)
    _, h, _ = sink.series["/baro/height_m"]
    assert abs(np.nanmedian(h[:50, 1])) < 1.0  # relative to the start
    assert "/baro/bias_m" not in sink.series
    assert "/metrics/baro/height_rms_m" not in sink.metrics  # no absolute height to score
    assert sink.events("floor")
