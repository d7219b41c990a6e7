"""Magnetometer calibration in the cases the start-of-walk turn does not cover.

Hand-held walk without receiver fixes (the AGPS-like stream's first fix comes at 31 s, GPS is
dropped at 30 s): the magnetic reference must come from navscope's own SPP position, and a
soft-iron fit the calibration turn cannot observe must fall back to hard iron only. Before both
fixes the filter heading drifted by > 100° and the PNS ended 200 m off on this seed."""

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
    assert "hard iron only" in est.calibration.note
    sv = np.linalg.svd(est.calibration.soft_iron_correction, compute_uv=False)
    assert sv.max() <= 1.3 and sv.min() >= 1 / 1.3
    # the calibrated field keeps its magnitude in every pose (pocket, hand, ear)
    ratio = est.result.field_ratio[np.isfinite(est.result.field_ratio)]
    assert np.percentile(np.abs(ratio - 1.0), 95) < 0.06
    m = sink.metrics
    assert m["/metrics/pns/walking_direction_error_mean_deg"] < 10.0
    assert m["/metrics/pns/max_2d_error_m"] < 40.0


def test_with_the_soft_iron_forced_the_heading_fails(handheld):
    """The same run with the plausibility bound disabled reproduces the failure it guards."""
    _, sink = run(handheld, {"attitude": {"soft_iron_max_deviation": 1e9}})
    # (about 30° since the low-passed tilt update: ≥ 2× the bound the calibrated run meets)
    assert sink.metrics["/metrics/pns/walking_direction_error_mean_deg"] > 20.0


def test_vehicle_calibrates_on_a_street_corner(tmp_path):
    """urban-drive never turns 340° in its first 5 min: the car's hard iron (25 % of the field)
    went uncorrected and the heading kept its initial magnetic error (48° RMS on this seed); two
    headings 90° apart observe the hard iron."""
    path = tmp_path / "drive.mcap"
    assert main(["simulate", "urban-drive", "-o", str(path), "--seed", "2"]) == 0
    block = load(open_recording(path))
    sink = CaptureSink()
    Pipeline(STAGES[:6], {}).run([block], sink)
    est = estimate(block, AttitudeSettings())
    assert est.mode == "vehicle" and "hard iron only (turn < 340°)" in est.calibration.note
    assert sink.metrics["/metrics/heading/filter_rmse_deg"] < 8.0
    # the same drive when the vehicle must turn 340° too (the old rule): the error comes back
    block = load(open_recording(path))
    sink = CaptureSink()
    Pipeline(STAGES[:6], {"attitude": {"vehicle_calibration_turn_deg": 340.0}}).run([block], sink)
    assert sink.metrics["/metrics/heading/filter_rmse_deg"] > 20.0
