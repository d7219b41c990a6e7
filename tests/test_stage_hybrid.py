"""Hybrid stage in replay on a simulated 300 s ``indoor-walk`` (AGPS ``/gps``), read back from the
.rrd: error bounds over the whole walk including both outages, rejection scoring, mode events."""

from __future__ import annotations

import pytest

from navscope.checks import RrdData
from navscope.cli import main

FAST = ["--set", "spp.enabled=false", "--set", "receiver.enabled=false",
        "--set", "attitude.peers=false", "--set", "attitude.single_gyro=false",
        "--set", "baro.enabled=false", "--set", "aiding.enabled=false"]


@pytest.fixture(scope="module")
def indoor(tmp_path_factory):
    d = tmp_path_factory.mktemp("hybrid")
    mcap = d / "indoor.mcap"
    assert main(["simulate", "indoor-walk", "-o", str(mcap), "--duration", "300",
                 "--seed", "1"]) == 0
    assert main(["replay", str(mcap), "--save", str(d / "h.rrd"), *FAST]) == 0
    return RrdData(d / "h.rrd")


def _m(data, name):
    return float(data.series(f"/metrics/hybrid/{name}").values[-1])


def test_hybrid_error_bounds_and_rejections(indoor):
    assert _m(indoor, "covered_fraction") == 1.0
    assert _m(indoor, "p95_2d_m") <= 8.0
    assert _m(indoor, "max_2d_m") <= 12.0
    assert _m(indoor, "gps_max_2d_m") > 15.0  # the stream has outliers to reject
    assert _m(indoor, "outliers") >= 5
    assert _m(indoor, "outlier_rejection_recall") >= 0.9
    assert _m(indoor, "good_fix_rejection_rate") <= 0.2


def test_hybrid_series_and_events(indoor):
    mode = indoor.series("/hybrid/mode").values.ravel()
    assert set(mode.tolist()) >= {1.0, 2.0}
    acc = indoor.series("/hybrid/fix_accepted").values.ravel()
    assert 0 < acc.mean() < 1
    assert len(indoor.series("/map/gps_rejected").t_ns) == int((acc == 0).sum())
    assert len(indoor.series("/world/hybrid").t_ns) > 2500  # 10 Hz over the whole walk
    levels = indoor.text_levels("/events")
    assert "WARN" in levels
