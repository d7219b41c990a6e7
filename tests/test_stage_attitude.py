"""Attitude stage and attitude metrics, end to end: a simulated recording (estimators.sim: pocket
walk with magnetic disturbances, GPS fixes, truth) written to MCAP, replayed with
``navscope replay``, the ``.rrd`` read back with :class:`navscope.checks.RrdData`.

:func:`write_sim_recording` is also used by ``benchmarks/report_attitude.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest

from estimators import frames as fr
from navscope.checks import RrdData
from navscope.cli import main
from recorders import messages as msg
from recorders.mcap_io import RecordingWriter

T0_NS = 1_700_000_000_000_000_000  # 2023-11-14 UTC
ORIGIN = (43.5605, 1.4685, 150.0)  # Toulouse


def field_ned_T(lat_deg=ORIGIN[0], lon_deg=ORIGIN[1], h_m=ORIGIN[2], t_ns=T0_NS):
    """The WMM field at the site (the simulator's reference field; NED, tesla)."""
    import datetime as dt

    from navscope.geomag import wmm_field

    return wmm_field(lat_deg, lon_deg, h_m, dt.datetime.fromtimestamp(t_ns / 1e9, dt.UTC))[
        "field_ned_T"]


def simulate(scenario="pocket", duration_s=150.0, seed=3, rest_s=10.0, disturbance_every_s=30.0,
             first_disturbance_s=40.0, placement=None):
    """Device truth, IMU, magnetometer and GPS fixes of a seeded simulation.

    scenario: ``pocket``/``belt``/``hand`` (placement of a walk with the calibration turn at the
    start; ``rest_s = 0`` starts in motion without the turn) or ``drive`` (urban drive);
    ``placement``: extra PlacementSettings fields."""
    from estimators.sim.gps_fix_model import GpsFixSettings, simulate_gps_fixes
    from estimators.sim.imu_model import ImuSettings, simulate_imu
    from estimators.sim.mag_model import MagSettings, simulate_mag

    rng = np.random.default_rng(seed)
    lat0 = math.radians(ORIGIN[0])
    if scenario == "drive":
        from estimators.sim.vehicle import DriveSettings, simulate_drive

        dev = simulate_drive(DriveSettings(duration_s=duration_s), rng, lat0, ORIGIN[2]).device
        ms = MagSettings(vehicle=True)
        env = [(0.0, duration_s + 1, "urban")]
    else:
        from estimators.sim.pedestrian import WalkSettings, simulate_walk
        from estimators.sim.placement import PlacementSettings, simulate_placement

        ws = WalkSettings(duration_s=duration_s, rest_s=rest_s)
        if rest_s == 0:
            ws = WalkSettings(duration_s=duration_s, rest_s=0.0, calibration_turn_deg=0.0,
                              calibration_turn_s=0.0, post_calibration_rest_s=0.0)
        walk = simulate_walk(ws, rng)
        dev = simulate_placement(walk, PlacementSettings(kind=scenario, **(placement or {})), rng,
                                 lat0, ORIGIN[2])
        times = tuple(np.arange(first_disturbance_s, duration_s - 25.0, disturbance_every_s))
        ms = MagSettings(disturbance_times_s=times)
        env = []
    imu = simulate_imu(dev, ImuSettings(), rng)
    mag = simulate_mag(dev, field_ned_T(), ms, rng)
    gps = simulate_gps_fixes(dev.time_s, dev.pos_ned_m, dev.vel_ned_mps, env, GpsFixSettings(),
                             rng)
    return dev, imu, mag, gps


def write_sim_recording(path, scenario="pocket", duration_s=150.0, seed=3, **kw) -> dict:
    """Write /imu and /imu/mag (device FLU), /gps/fix, /gps/velocity (ENU), /truth/state
    (heading through device_heading_deg) and /truth/events ("magnetic disturbance start
    kind=..." / "... end kind=...", the format of navscope.scenarios)."""
    dev, imu, mag, gps = simulate(scenario, duration_s, seed, **kw)
    t = imu.time_s
    stamps = T0_NS + np.round(t * 1e9).astype(np.int64)
    n = len(t)
    lat, lon, h = pymap3d.ned2geodetic(dev.pos_ned_m[:, 0], dev.pos_ned_m[:, 1],
                                       dev.pos_ned_m[:, 2], *ORIGIN)
    heading = fr.device_heading_deg(dev.quat_nb_wxyz, 60.0)
    vel = dev.vel_ned_mps
    walking = np.where(np.hypot(vel[:, 0], vel[:, 1]) > 0.2,
                       np.degrees(np.arctan2(vel[:, 1], vel[:, 0])), np.nan)
    truth = {"stamp_ns": stamps, "lat_deg": lat, "lon_deg": lon, "height_m": h,
             "pos_enu_m": np.column_stack([dev.pos_ned_m[:, 1], dev.pos_ned_m[:, 0],
                                           -dev.pos_ned_m[:, 2]]),
             "vel_ned_mps": vel, "quat_wxyz_frd2ned": dev.quat_nb_wxyz, "heading_deg": heading,
             "walking_heading_deg": walking, "floor": np.zeros(n, np.int32)}
    g_ns = T0_NS + np.round(gps.time_s * 1e9).astype(np.int64)
    ok = gps.valid
    glat, glon, gh = pymap3d.ned2geodetic(gps.pos_ned_m[ok, 0], gps.pos_ned_m[ok, 1],
                                          gps.pos_ned_m[ok, 2], *ORIGIN)
    gv = gps.vel_ned_mps[ok]
    with RecordingWriter(path, overwrite=True) as w:
        w.write_columns("/imu", msg.Imu, {"stamp_ns": stamps,
                                          "accel_mps2": fr.frd_to_flu(imu.accel_frd_mps2),
                                          "gyro_radps": fr.frd_to_flu(imu.gyro_frd_radps)})
        w.write_columns("/imu/mag", msg.MagneticField,
                        {"stamp_ns": stamps, "field_T": fr.frd_to_flu(mag.mag_frd_T)})
        w.write_columns("/truth/state", msg.TruthState, truth)
        for k in range(int(ok.sum())):
            w.write("/gps/fix", msg.NavSatFix(int(g_ns[ok][k]), float(glat[k]), float(glon[k]),
                                              float(gh[k])))
            w.write("/gps/velocity", msg.GpsVelocity(int(g_ns[ok][k]), (
                float(gv[k, 1]), float(gv[k, 0]), float(-gv[k, 2]))))
        for d in mag.disturbances:
            for edge, t_s in (("start", d.start_s), ("end", d.end_s)):
                w.write("/truth/events", msg.TextEvent(
                    T0_NS + int(round(t_s * 1e9)), "INFO",
                    f"magnetic disturbance {edge} kind={d.kind} strength={d.strength:.2f}"))
    return {"dev": dev, "imu": imu, "mag": mag, "gps": gps, "stamps": stamps}


@pytest.fixture(scope="module")
def pocket_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("att")
    mcap, rrd = d / "pocket.mcap", d / "pocket.rrd"
    info = write_sim_recording(mcap, "pocket", duration_s=180.0, seed=3)
    assert main(["replay", str(mcap), "--save", str(rrd)]) == 0
    return RrdData(rrd), info


def _metric(data, name):
    return float(data.series(f"/metrics/heading/{name}").values.ravel()[-1])


def test_heading_sources_logged_with_the_contract(pocket_run):
    data, info = pocket_run
    for source in ("gyro", "mag", "ikf", "filter", "single_gyro", "truth", "gps"):
        s = data.series(f"/heading/{source}")
        assert s.t_ns is not None and np.all(np.diff(s.t_ns) > 0), source  # one value per time
        v = s.values
        finite = v[np.isfinite(v)]
        assert finite.min() >= -180.0 and finite.max() < 180.0
        # NaN at wraps: no jump across ±180 between consecutive finite samples
        steps = np.abs(np.diff(v))
        assert not np.any(steps[np.isfinite(steps)] > 180.0), source
    filt = data.series("/heading/filter")
    assert np.isnan(filt.values).any()  # the walk turns through south: wraps were broken
    # full rate: 100 Hz after the 2 s initialisation
    assert len(filt.t_ns) >= 0.98 * (len(info["stamps"]) - 200)
    raw, easr = data.series("/attitude/euler_raw"), data.series("/attitude/euler_easr")
    assert raw.values.shape[1] == 3 and easr.values.shape[1] == 3
    for ent in ("/attitude/filter/heading_sigma_deg", "/attitude/filter/gyro_bias_dps",
                "/attitude/filter/mag_trusted", "/attitude/filter/interference_detected",
                "/attitude/filter/easr_active", "/world/device"):
        assert ent in data.entities, ent
    sig = data.series("/attitude/filter/heading_sigma_deg")
    assert 8 <= len(sig.t_ns) / 180.0 <= 12  # decimated to 10 Hz


def test_filter_accuracy_and_gyro_drift(pocket_run):
    data, _ = pocket_run
    # regression bounds of this seed (measured 0.5° / +0.3° / 1.2° since the low-passed
    # accelerometer update, 2.2° / +2.1° / 3.6° before; issue 5 targets are
    # reported by benchmarks/report_attitude.py)
    assert _metric(data, "filter_rmse_deg") < 1.5
    assert abs(_metric(data, "filter_mean_deg")) < 1.0
    assert _metric(data, "filter_p99_deg") < 4.0
    # gyro-only drift visible (measured 4.3°/min), the filter far better than gyro-only and
    # than the magnetometer
    assert _metric(data, "gyro_drift_deg_per_min") > 1.0
    assert _metric(data, "gyro_rmse_deg") > 2.0 * _metric(data, "filter_rmse_deg")
    assert _metric(data, "mag_rmse_deg") > 2.0 * _metric(data, "filter_rmse_deg")
    # pessimistic on this clean 3-min walk (0.33: the error is 0.5°, the σ the modelled 1.5°
    # magnetic perturbation's); the issue's [0.5, 2] is judged on the 13-min pocket walks
    assert 0.25 <= _metric(data, "filter_normalised_error_rms") <= 2.0
    # metrics against the logged series agree with an independent evaluation of the .rrd
    from navscope.checks import Evaluator

    rms = Evaluator(data, (10.0, None)).eval('rms("/heading/filter" - "/heading/truth")')
    assert rms == pytest.approx(_metric(data, "filter_rmse_deg"), rel=0.05)


def test_easr_dead_reckoning_metric(pocket_run):
    """Fig. 4.28 metric: known geometry (100 m north at 1 m/s, device 30° off the walking
    direction; the raw-Euler heading flips by 180° for the last quarter as at the singularity,
    the EASR heading does not) and the value the stage logs."""
    from navscope.stages.attitude_metrics import easr_dead_reckoning

    t_ns = (np.arange(1001) * 0.1 * 1e9).astype(np.int64)
    yaw = np.where(np.arange(1001) < 750, 30.0, 210.0)
    q = np.asarray(fr.euler_zyx_to_quat(np.zeros(1001), np.zeros(1001), np.radians(yaw)))
    vel = np.tile([1.0, 0.0, 0.0], (1001, 1))
    pos = np.column_stack([np.arange(1001) * 0.1, np.zeros(1001)])
    raw_m, easr_m = easr_dead_reckoning(t_ns, q, np.full(1001, 30.0), vel, pos)
    assert easr_m < 0.2
    assert raw_m == pytest.approx(50.0, abs=0.5)  # 75 m north, 25 m back south
    data, _ = pocket_run
    ratio = _metric(data, "easr_dr_error_ratio")
    assert ratio == pytest.approx(_metric(data, "easr_dr_final_error_raw_m")
                                  / _metric(data, "easr_dr_final_error_easr_m"), rel=1e-6)


def test_interference_detection_and_events(pocket_run):
    data, info = pocket_run
    kinds = {d.kind for d in info["mag"].disturbances}
    assert {"magnitude", "rotation"} <= kinds
    assert _metric(data, "interference_recall") >= 0.9
    assert _metric(data, "interference_false_alarm_rate") <= 0.05
    assert _metric(data, "interference_rotation_detected_fraction") < 0.2
    assert _metric(data, "mag_rmse_disturbed_deg") > \
        2.0 * _metric(data, "filter_rmse_disturbed_deg")
    texts = data.store.reader(index="time", contents="/events").to_arrow_table()
    lines = [str(x) for x in texts.column("/events:TextLog:text").combine_chunks().flatten()
             .to_pylist()]
    starts = [x for x in lines if x.startswith("magnetic interference start")]
    n_magnitude = sum(d.kind == "magnitude" for d in info["mag"].disturbances)
    assert n_magnitude <= len(starts) <= n_magnitude + 3
    assert any(x.startswith("attitude: pedestrian mode") for x in lines)
    levels = data.text_levels("/events")
    assert "WARN" not in levels  # interference is INFO (WARN is reserved for GPS rejections)


def test_products_for_later_stages(tmp_path):
    """The stage's products on a short hand-held recording; no truth ⇒ no metrics stage."""
    from navscope.pipeline import Events
    from navscope.source import load, open_recording
    from navscope.stages.attitude import AttitudeSettings, AttitudeStage

    mcap = tmp_path / "hand.mcap"
    write_sim_recording(mcap, "handheld", duration_s=40.0, seed=5)
    block = load(open_recording(mcap), topics=["/imu", "/imu/mag", "/gps/fix", "/gps/velocity"])
    block.products["events"] = Events()

    from navscope.sink import RerunSink

    sink = RerunSink("test-attitude-products")
    sink.save(tmp_path / "hand.rrd", None)
    AttitudeStage(AttitudeSettings(peers=False)).process(block, sink)
    sink.close()
    att = block.products["attitude"]
    n = len(block.columns["/imu"]["stamp_ns"])
    for key in ("t_ns", "heading_deg", "heading_sigma_deg", "mag_trusted", "interference"):
        assert len(att[key]) == n, key
    assert att["quat_wxyz_frd2ned"].shape == (n, 4)
    assert att["mode"] == "pedestrian"
    assert np.isfinite(att["heading_deg"][att["init_index"]:]).all()


def test_mode_setting_is_validated(tmp_path):
    mcap = tmp_path / "short.mcap"
    write_sim_recording(mcap, "belt", duration_s=20.0, seed=1)
    assert main(["replay", str(mcap), "--headless", "--set", "attitude.mode=boat"]) != 0


def test_vertical_axis_frame_is_a_proper_rotation_onto_z():
    from navscope.stages.attitude import vertical_axis_frame

    for k in range(3):
        for sign in (1.0, -1.0):
            f = np.zeros((50, 3))
            f[:, k] = -9.8 * sign
            f[:, (k + 1) % 3] = 0.5  # a little tilt
            P = vertical_axis_frame(f)
            assert np.allclose(P @ P.T, np.eye(3)) and np.isclose(np.linalg.det(P), 1.0)
            assert np.argmax(np.abs(P @ f[0])) == 2  # the vertical axis is z in that frame


@pytest.mark.parametrize(("axis", "seed"), [("x", 7), ("y", 3)])
def test_single_gyro_on_a_belt_with_a_horizontal_z_axis(tmp_path, axis, seed):
    """A belt device holding its x or y axis vertical: the single-gyro filter keeps the
    near-vertical gyro (before: the z gyro, then horizontal, gave 30-70° RMS; these two give
    9.5° and 3.4°)."""
    from navscope import stages
    from tests.stage_sink import run_stages

    path = tmp_path / "belt.mcap"
    assert main(["simulate", "pocket-walk", "-o", str(path), "--seed", str(seed), "--set",
                 "placement.kind=belt", "--set", f"placement.belt_vertical_axis={axis}"]) == 0
    wanted = ("sensors", "gps", "truth", "spp", "attitude", "attitude_metrics")
    sink = run_stages(path, [s for s in stages.ALL if s.name in wanted])
    assert sink.metrics["/metrics/heading/single_gyro_rmse_deg"] < 15.0


@pytest.mark.parametrize("seed", [3, 4])
def test_gyro_heading_removes_the_turn_on_bias_of_the_whole_rest(seed):
    """The ``gyro`` source removes the mean rate of the whole initial rest (10 s here), not the
    filter's 2 s initialisation window: closer to the true turn-on bias (the in-run drift is
    what the gyro heading is there to show)."""
    from estimators.attitude import filter as af

    _, imu, mag, _ = simulate("pocket", 40.0, seed=seed)
    t = imu.time_s
    res = af.run_attitude_filter(t, imu.gyro_frd_radps, imu.accel_frd_mps2, mag.mag_frd_T)
    assert res.static_init
    b_true = (imu.gyro_bias_frd_radps + imu.gyro_gsens_frd_radps)[t < 9.0].mean(axis=0)
    b_rest = af.turn_on_gyro_bias(t, imu.gyro_frd_radps, imu.accel_frd_mps2, res)
    err_rest = np.degrees(np.linalg.norm(b_rest - b_true))
    err_init = np.degrees(np.linalg.norm(res.static_gyro_bias_frd_radps - b_true))
    assert err_rest < 0.1  # °/s: 10 s of 1 °/s per-sample noise, three axes
    assert err_rest < err_init


@pytest.fixture(scope="module")
def handheld_runs(tmp_path_factory):
    """A hand-held walk (device moved between hand, pocket and ear) replayed with the
    pedestrian tilt-aided calibration on and off."""
    d = tmp_path_factory.mktemp("handheld")
    mcap = d / "handheld.mcap"
    assert main(["simulate", "handheld-walk", "-o", str(mcap), "--duration", "120",
                 "--seed", "1"]) == 0
    runs = {}
    for on in (True, False):
        rrd = d / f"tilt-{on}.rrd"
        assert main(["replay", str(mcap), "--save", str(rrd), "--set", "spp.enabled=false",
                     "--set", "receiver.enabled=false", "--set", "pns.enabled=false",
                     "--set", f"attitude.pedestrian_tilt_calibration={str(on).lower()}"]) == 0
        runs[on] = RrdData(rrd)
    return runs


def test_tilt_aided_calibration_of_a_hand_held_phone(handheld_runs):
    """The calibration turn sees the phone level in the hand only; its fit left the soft iron
    unobserved and the pocket and ear poses showed the field a few % off, flagged as
    interference on a walk without any. The whole-walk fit from strength and dip removes most
    of those false flags and the heading error that the gyro-only stretches built up."""
    import pyarrow.compute as pc

    on, off = handheld_runs[True], handheld_runs[False]
    tbl = on.store.reader(index="time", contents="/events").to_arrow_table()
    texts = " ".join(str(x) for x in pc.list_flatten(tbl.column("/events:TextLog:text"))
                     .to_pylist())
    assert "re-calibrated on the whole walk" in texts

    def flagged(data):
        return float(np.mean(data.series("/attitude/filter/interference_detected").values))

    assert flagged(on) < 0.5 * flagged(off)
    assert _metric(on, "filter_rmse_deg") < 0.6 * _metric(off, "filter_rmse_deg")
