"""Live hybrid stage (the causal navigator of ``navscope record --estimators``) on a simulated
300 s ``indoor-walk`` with both GPS outages: the same result on 0.2 s live windows as on one
block (truth absent from the windows, so the track provably never reads it), error bounds
against truth, alignment at the first accepted fix, the in-flight magnetometer calibration and
the WMM reference as events, and bad settings as one line."""

from __future__ import annotations

import numpy as np
import pytest

from navscope.checks import RrdData
from navscope.cli import main
from navscope.errors import UserError
from navscope.live import LiveSink, LiveView
from navscope.pipeline import Pipeline
from navscope.sink import RerunSink
from navscope.source import load, open_recording
from navscope.stages.basic import GpsStage, SensorsStage
from navscope.stages.live_hybrid import LiveHybridStage
from tests.recordings import LIVE_TOPICS, live_items, live_windows
from tests.rrd_compare import assert_same_rrd
from tests.stage_sink import CaptureSink

ONLY_LIVE = ["--set", "live_hybrid.enabled=true"] + [
    arg for stage in ("spp", "receiver", "attitude", "attitude_metrics", "pns", "pns_metrics",
                      "baro", "aiding", "hybrid", "acquisition")
    for arg in ("--set", f"{stage}.enabled=false")]


@pytest.fixture(scope="module")
def mcap(tmp_path_factory):
    path = tmp_path_factory.mktemp("live_hybrid") / "indoor.mcap"
    assert main(["simulate", "indoor-walk", "-o", str(path), "--duration", "300",
                 "--seed", "1"]) == 0
    return path


@pytest.fixture(scope="module")
def replayed(mcap):
    rrd = mcap.with_name("replay.rrd")
    assert main(["replay", str(mcap), "--save", str(rrd), *ONLY_LIVE]) == 0
    return RrdData(rrd)


def _events(data) -> list[tuple[int, str]]:
    tbl = data.store.reader(index="time", contents="/events").to_arrow_table()
    times = np.asarray(tbl.column("time").to_numpy(zero_copy_only=False),
                       "datetime64[ns]").astype(np.int64)
    return [(int(t), x[0]) for t, x in zip(times, tbl.column("/events:TextLog:text").to_pylist(),
                                           strict=True) if x]


def _m(data, name):
    return float(data.series(f"/metrics/hybrid_live/{name}").values[-1])


def test_live_track_error_bounds_and_alignment(replayed):
    # thesis: within 10 m of the reference path on one real trial; the replay's batch hybrid
    # does p95 ≈ 5 m here, the causal one (speed model and magnetometer learnt in flight) less
    assert _m(replayed, "p95_2d_m") <= 9.0
    assert _m(replayed, "max_2d_m") <= 12.0
    assert abs(_m(replayed, "alignment_latency_s")) <= 1.0  # issue #10: ≤ 1 s
    err = replayed.series("/errors/hybrid_live_2d_m")
    mode = replayed.series("/hybrid_live/mode").values.ravel()
    assert {1.0, 2.0} <= set(mode)  # MEMS standalone through the outages, hybrid around them
    # 5 Hz from the first accepted fix (a cold start: ≈ 30 s) to the end
    assert np.isfinite(err.values).all() and err.t_ns.size > 5 * 230
    # the σ the filter reports covers its error most of the time (no NEES here: decimated)
    sigma = replayed.series("/hybrid_live/sigma_2d_m")
    np.testing.assert_array_equal(sigma.t_ns, err.t_ns)
    assert np.mean(err.values.ravel() <= 3.0 * sigma.values.ravel()) >= 0.9


def test_streaming_heading_after_the_in_flight_calibration(replayed):
    events = _events(replayed)
    texts = [text for _t, text in events]
    assert any(t.startswith("live_hybrid: reference field WMM at") for t in texts), texts
    cal = [t for t, text in events if text.startswith("live_hybrid: magnetometer calibrated")]
    assert len(cal) == 1, texts
    live = replayed.series("/heading/filter_live")
    truth = replayed.series("/heading/truth")
    v, tv = live.values.ravel(), truth.values.ravel()
    both = np.isfinite(v[1:]) & np.isfinite(v[:-1])
    assert (np.abs(np.diff(v))[both] <= 180.0).all()  # NaN between samples across ±180°
    after = (live.t_ns > cal[0] + 20e9) & np.isfinite(v)  # the filter has converged to it
    ok = np.isfinite(tv)
    ref = np.interp(live.t_ns[after], truth.t_ns[ok], np.unwrap(np.radians(tv[ok])))
    d = np.degrees(np.angle(np.exp(1j * (np.radians(v[after]) - ref))))
    assert after.sum() > 500 and np.percentile(np.abs(d), 95) <= 5.0


def test_live_windows_give_the_one_block_result_without_truth(tmp_path, mcap, replayed):
    block = load(open_recording(mcap), topics=LIVE_TOPICS)
    stages = [SensorsStage, GpsStage, LiveHybridStage]
    overrides = {"live_hybrid": {"enabled": True}}
    batch = RerunSink("w")
    batch.save(tmp_path / "batch.rrd")
    Pipeline(stages, overrides).run([block], batch)
    batch.close()
    sink = LiveSink("w")
    sink.save(tmp_path / "live.rrd")
    view = LiveView(sink, estimators=True)
    view.pipeline.run(view.blocks(live_windows(live_items(block))), sink)
    sink.close()
    assert [s.name for s in view.pipeline.stages] == ["sensors", "gps", "live_hybrid"]
    assert_same_rrd(tmp_path / "live.rrd", tmp_path / "batch.rrd", rtol=0, atol=0)
    # the replay that also had /truth/state (scored) logged the same track; not bit for bit: its
    # ENU origin is the first truth position, here the first fix (the fixes' local N/E differ)
    live = RrdData(tmp_path / "live.rrd")
    a, b = live.series("/map/hybrid_live"), replayed.series("/map/hybrid_live")
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_allclose(a.values, b.values, rtol=0, atol=1e-7)  # deg: 1 cm
    a, b = live.series("/hybrid_live/sigma_2d_m"), replayed.series("/hybrid_live/sigma_2d_m")
    np.testing.assert_allclose(a.values, b.values, rtol=1e-6)


def test_without_a_magnetometer_the_offset_state_turns_the_relative_heading(mcap):
    """No /imu/mag (walk_0827's IMU): the filter starts on a synthetic field, its heading is
    relative to the start, and the EKF's offset state (σ π at alignment) turns it to the GPS
    course; the calibration is given up at once, with a warning."""
    block = load(open_recording(mcap), topics=[t for t in LIVE_TOPICS if t != "/imu/mag"])
    block.columns["/truth/state"] = load(open_recording(mcap),
                                         topics=["/truth/state"]).columns["/truth/state"]
    pipe = Pipeline([LiveHybridStage], {"live_hybrid": {"enabled": True}})
    sink = CaptureSink()
    pipe.run([block], sink)
    assert sink.metrics["/metrics/hybrid_live/p95_2d_m"] <= 9.0  # 6.4 m (6.3 with the field)
    assert sink.events("live_hybrid: magnetometer not calibrated (no magnetometer)")


@pytest.mark.parametrize("section, key, value, message", [
    ("live_hybrid", "rate_hz", 0, "live_hybrid.rate_hz must be positive"),
    ("live_hybrid", "log_rate_hz", -1, "live_hybrid.log_rate_hz must be positive"),
    ("pns", "mode", "sideways", "pns.mode must be one of auto, constrained, unconstrained"),
    ("hybrid", "gps", "gps3", "hybrid.gps must be gps or gps2"),
])
def test_bad_settings_are_one_line(section, key, value, message):
    overrides = {"live_hybrid": {"enabled": True}}
    overrides.setdefault(section, {})[key] = value
    with pytest.raises(UserError, match=message) as err:
        Pipeline([LiveHybridStage], overrides)
    assert "\n" not in str(err.value)


def test_field_slower_than_the_imu_gives_the_one_block_result(tmp_path, mcap):
    """An MTi at a higher IMU rate than its field rate (1 kHz / 100 Hz live): each sample takes
    the newest field sample, so the windows still give exactly the one-block result."""
    block = load(open_recording(mcap), topics=LIVE_TOPICS)
    block.columns["/imu/mag"] = {k: v[::7] for k, v in block.columns["/imu/mag"].items()}
    overrides = {"live_hybrid": {"enabled": True}}
    sinks = {}
    for name in ("one", "windows"):
        sinks[name] = RerunSink("f")
        sinks[name].save(tmp_path / f"{name}.rrd")
    Pipeline([SensorsStage, GpsStage, LiveHybridStage], overrides).run([block], sinks["one"])
    view = LiveView(sinks["windows"], overrides, estimators=True)
    view.pipeline.run(view.blocks(live_windows(live_items(block))), sinks["windows"])
    for sink in sinks.values():
        sink.close()
    one = RrdData(tmp_path / "one.rrd")
    assert one.series("/world/hybrid_live").t_ns.size > 1000
    assert_same_rrd(tmp_path / "windows.rrd", tmp_path / "one.rrd", rtol=0, atol=0)
