"""Magnetometer calibration in the cases the start-of-walk turn does not cover.

Hand-held walk without receiver fixes (the AGPS-like stream's first fix comes at 31 s, GPS is
dropped at 30 s): the magnetic reference must come from navscope's own SPP position, and a
soft-iron fit the calibration turn cannot observe must fall back to hard iron only, and the
whole walk's tilt-aided fit then calibrates the soft iron. Before the first two fixes the filter
heading drifted by > 100° and the PNS ended 200 m off on this seed."""

from __future__ import annotations

import numpy as np
import pytest

from navscope import stages
from navscope.cli import main
from navscope.pipeline import Pipeline
from navscope.source import Drop, load, open_recording
from navscope.stages.attitude import AttitudeSettings, estimate
from tests.stage_sink import CaptureSink

STAGES = [stages.SensorsStage, stages.GpsStage, stages.TruthStage, stages.SppStage,
          stages.AttitudeStage, stages.AttitudeMetricsStage, stages.PnsStage,
          stages.PnsMetricsStage]


@pytest.fixture(scope="module")
def handheld(tmp_path_factory):
    path = tmp_path_factory.mktemp("hh") / "handheld.mcap"
    assert main(["simulate", "handheld-walk", "-o", str(path), "--seed", "1"]) == 0
    return path


def run(path, overrides=None):
    block = load(open_recording(path), [Drop.parse("/gps/**@30:"), Drop.parse("/gnss/**@30:")])
    assert not (block.columns["/gps/fix"]["status"] >= 0).any()  # no receiver fix at all
    sink = CaptureSink()
    Pipeline(STAGES, overrides or {}).run([block], sink)
    return block, sink


def test_reference_from_spp_and_implausible_soft_iron_rejected(handheld):
    block, sink = run(handheld)
    est = estimate(block, AttitudeSettings())  # the stage's estimate, SPP product in the block
    assert np.isfinite(est.reference.total_T) and 40 < est.reference.dip_deg < 80  # WMM, Toulouse
    assert "hard iron only" in est.notes[0]  # the turn fit
    # then the whole walk's tilt-aided fit, which sees the pocket and ear poses
    assert "re-calibrated on the whole walk" in est.calibration.note
    sv = np.linalg.svd(est.calibration.soft_iron_correction, compute_uv=False)
    assert sv.max() <= 1.3 and sv.min() >= 1 / 1.3
    # the calibrated field keeps its magnitude in every pose (pocket, hand, ear): measured
    # 0.45 % (p95), 5 % with the turn fit alone
    ratio = est.result.field_ratio[np.isfinite(est.result.field_ratio)]
    assert np.percentile(np.abs(ratio - 1.0), 95) < 0.015
    m = sink.metrics
    assert m["/metrics/pns/walking_direction_error_mean_deg"] < 6.0  # measured 4.1°
    assert m["/metrics/pns/max_2d_error_m"] < 15.0  # measured 9.8 m (15.1 m with the turn fit)


def test_with_the_soft_iron_forced_the_heading_fails(handheld):
    """The same run with the plausibility bound disabled and the turn fit alone reproduces the
    failure the bound guards; the whole walk's tilt-aided fit, started from that implausible
    soft iron, repairs it."""
    forced = {"soft_iron_max_deviation": 1e9}
    _, sink = run(handheld, {"attitude": {**forced, "pedestrian_tilt_calibration": False}})
    # (about 27° since the low-passed tilt update: ≥ 2× the bound the calibrated run meets)
    assert sink.metrics["/metrics/pns/walking_direction_error_mean_deg"] > 20.0
    _, sink = run(handheld, {"attitude": forced})
    assert sink.metrics["/metrics/pns/walking_direction_error_mean_deg"] < 6.0  # measured 4.2°


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    path = tmp_path_factory.mktemp("drive") / "drive.mcap"
    assert main(["simulate", "urban-drive", "-o", str(path), "--seed", "9"]) == 0
    return path


def _drive_heading_rmse(path, overrides):
    sink = CaptureSink()
    Pipeline(STAGES[:6], overrides).run([load(open_recording(path))], sink)
    return sink.metrics["/metrics/heading/filter_rmse_deg"]


def test_vehicle_calibrates_on_the_gps_course(drive):
    """A car never turns 340° in its first minutes and its hard iron is 25 % of the field: the
    hard and soft iron are fitted on the GPS course of the whole drive. The calibrated field,
    under the simulated true attitude, points to within 2° RMS of magnetic north, and the
    heading beats the street-corner fit from a gyro-strapdown attitude (on this seed the corner
    fit leaves a 31° heading error; measured 2.6° RMS with the course)."""
    from estimators import frames as fr
    from navscope.scenarios.build import Scenario

    block = load(open_recording(drive))
    est = estimate(block, AttitudeSettings(peers=False, single_gyro=False))
    assert est.mode == "vehicle" and "GPS course" in est.calibration.note
    sim = Scenario("urban-drive", seed=9)
    m_ned = fr.quat_rotate(sim.device.quat_nb_wxyz, est.calibration.apply(sim.mag.mag_frd_T))
    clean = ~sim.mag.disturbed
    az = np.arctan2(m_ned[clean, 1], m_ned[clean, 0])
    az_true = np.arctan2(sim.mag.field_ned_T[clean, 1], sim.mag.field_ned_T[clean, 0])
    err = np.degrees(np.angle(np.exp(1j * (az - az_true))))
    assert np.sqrt(np.mean(err**2)) < 2.0  # measured 1.6° (the fit uses the IKF tilt)
    gps = _drive_heading_rmse(drive, {})
    corner = _drive_heading_rmse(drive, {"attitude": {"vehicle_gps_calibration": False}})
    assert gps < 3.5 and corner > 3.0 * gps
    # the corner fit when the vehicle must turn 340° too (no fit at all): the car's hard iron
    # stays in the field and the heading keeps its initial magnetic error
    assert _drive_heading_rmse(drive, {"attitude": {"vehicle_calibration_turn_deg": 340.0,
                                                    "vehicle_gps_calibration": False}}) > 20.0


def test_vehicle_without_gps_velocity_keeps_the_corner_fit(drive):
    """Without ``/gps/velocity`` the course calibration cannot run: the street-corner rule
    stands (here it finds no corner) and the notes say so."""
    block = load(open_recording(drive), [Drop.parse("/gps/velocity")])
    est = estimate(block, AttitudeSettings(peers=False, single_gyro=False, mode="vehicle"))
    assert "GPS course" not in est.calibration.note  # on this seed: no 85° turn in 300 s
    assert "no GPS velocity for the course calibration: the turn fit stands" in est.notes
