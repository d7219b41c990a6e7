"""The vehicle stage end to end: a simulated drive written to MCAP, ``navscope replay``, the
``.rrd`` read back with :class:`navscope.checks.RrdData`."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import frames as fr
from estimators.gnss.time import gps_to_utc_ns
from navscope.checks import RrdData
from navscope.cli import main
from recorders import messages as msg
from recorders.mcap_io import RecordingWriter
from tests.vehicle_drive import simulate_urban_drive


def write_drive(path, duration_s=120.0, seed=11, iono=True):
    sim = simulate_urban_drive(seed=seed, duration_s=duration_s)
    t0 = sim.t0_utc_ns
    stamps = t0 + np.round(sim.imu_t_s * 1e9).astype(np.int64)
    dev = sim.truth.device
    truth_ns = t0 + np.round(sim.truth.time_s * 1e9).astype(np.int64)
    n = truth_ns.size
    truth = {"stamp_ns": truth_ns, "lat_deg": np.degrees(sim.truth_lat),
             "lon_deg": np.degrees(sim.truth_lon), "height_m": sim.truth_h,
             "pos_enu_m": dev.pos_ned_m[:, [1, 0, 2]] * [1, 1, -1],
             "vel_ned_mps": dev.vel_ned_mps, "quat_wxyz_frd2ned": dev.quat_nb_wxyz,
             "heading_deg": fr.device_heading_deg(dev.quat_nb_wxyz),
             "walking_heading_deg": np.full(n, np.nan), "floor": np.zeros(n, np.int32)}
    with RecordingWriter(path, overwrite=True) as w:
        w.write_columns("/imu", msg.Imu, {"stamp_ns": stamps,
                                          "accel_mps2": fr.frd_to_flu(sim.imu.accel_frd_mps2),
                                          "gyro_radps": fr.frd_to_flu(sim.imu.gyro_frd_radps)})
        w.write_columns("/imu/mag", msg.MagneticField,
                        {"stamp_ns": stamps, "field_T": fr.frd_to_flu(sim.mag_frd_T)})
        w.write_columns("/baro", msg.FluidPressure,
                        {"stamp_ns": t0 + np.round(sim.baro_t_s * 1e9).astype(np.int64),
                         "pressure_Pa": sim.baro_pressure_pa})
        w.write_columns("/truth/state", msg.TruthState, truth)
        for e in sim.nav.ephemerides:
            w.write("/gnss/ephemeris", msg.Ephemeris(t0, e))
        if iono:
            w.write("/gnss/iono", msg.GpsIono(t0, sim.nav.iono_alpha, sim.nav.iono_beta, "sim"))
        for e in sim.raw:
            k = e.prn.size
            w.write("/gnss/raw", msg.GnssRaw(
                int(gps_to_utc_ns(e.week, e.tow_s)), e.tow_s, e.week,
                np.full(k, ord("G"), np.uint8), e.prn.astype(np.uint8), ["1C"] * k,
                e.pseudorange_m, np.full(k, np.nan), e.doppler_hz, e.cn0_dbhz, np.full(k, 10.0),
                np.full(k, 3.0)))
    return sim


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    d = tmp_path_factory.mktemp("veh")
    mcap, rrd = d / "drive.mcap", d / "drive.rrd"
    sim = write_drive(mcap)
    assert main(["replay", str(mcap), "--save", str(rrd), "--set", "vehicle.force=true"]) == 0
    return RrdData(rrd), sim


def _metric(data, name):
    return float(data.series(f"/metrics/vehicle/{name}").values.ravel()[-1])


def test_tracks_and_internals_logged(replayed):
    data, _ = replayed
    for source in ("tight", "loose", "ins"):
        pts = data.series(f"/world/{source}")
        assert pts.t_ns is not None and len(pts.t_ns) > 100
        assert len(data.series(f"/map/{source}").t_ns) == len(pts.t_ns)
    speed = data.series("/vehicle/along_track_speed_mps")
    assert speed.values.shape[1] == 2
    used = data.series("/vehicle/satellites_used")
    assert used.values[:, 0].max() >= 4
    ok = data.series("/vehicle/geometry_ok").values.ravel()
    assert set(np.unique(ok)) <= {0.0, 1.0}
    assert data.series("/vehicle/height_m").values.shape[1] == 2
    tilt = data.series("/vehicle/tilt_correction_deg").values.ravel()
    assert np.all(np.isfinite(tilt)) and np.abs(tilt).max() < 10.0


def test_metrics_against_truth(replayed):
    data, sim = replayed
    assert _metric(data, "distance_m") == pytest.approx(sim.distance_m, rel=0.05)
    assert _metric(data, "tight_max_horizontal_m") < 10.0  # measured 4.0 m
    assert _metric(data, "tight_p95_vertical_m") < 3.0  # measured 1.75 m
    assert _metric(data, "ins_max_horizontal_m") > _metric(data, "tight_max_horizontal_m")
    assert np.isfinite(_metric(data, "loose_p95_horizontal_m"))


def test_broadcast_ionosphere_from_the_recording(replayed, tmp_path):
    """``/gnss/iono`` feeds the Klobuchar model (an event says so); without it the height
    carries the ionospheric lift (the same drive: p95 vertical 1.75 m -> 6.0 m)."""
    data, _ = replayed
    assert any("vehicle: Klobuchar α/β from /gnss/iono (sim)" in e for e in _events(data))
    mcap, rrd = tmp_path / "bare.mcap", tmp_path / "bare.rrd"
    write_drive(mcap, iono=False)
    assert main(["replay", str(mcap), "--save", str(rrd), "--set", "vehicle.force=true"]) == 0
    bare = RrdData(rrd)
    assert not any("Klobuchar" in e for e in _events(bare))
    assert _metric(bare, "tight_p95_vertical_m") > 2.0 * _metric(data, "tight_p95_vertical_m")


def _events(data) -> list[str]:
    table = data.store.reader(index="time", contents="/events").to_arrow_table()
    return [str(x) for x in table.column("/events:TextLog:text").to_pylist()]


def test_not_run_for_a_walk(tmp_path):
    from tests.recordings import write_circle_recording

    mcap, rrd = tmp_path / "walk.mcap", tmp_path / "walk.rrd"
    write_circle_recording(mcap, duration_s=30.0)
    assert main(["replay", str(mcap), "--save", str(rrd)]) == 0
    with pytest.raises(Exception):  # noqa: B017 - no vehicle entity at all
        RrdData(rrd).series("/world/tight")
