"""The static INS baselines (``ins`` stage) on seeded ``static`` recordings: C-INS drift within
the 15-state covariance, E-INS an order of magnitude below it, nothing on a moving recording."""

from __future__ import annotations

import numpy as np
import pytest

from navscope import stages
from navscope.cli import main
from tests.stage_sink import run_stages


@pytest.fixture(scope="module")
def static_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("static")
    sinks = []
    for seed in (1, 2, 3, 4):
        path = d / f"static{seed}.mcap"
        assert main(["simulate", "static", "-o", str(path), "--seed", str(seed)]) == 0
        sinks.append(run_stages(path, stages.ALL))
    return sinks


def test_cins_drift_agrees_with_covariance(static_runs):
    final = np.array([s.metrics["/metrics/ins/cins_final_m"] for s in static_runs])
    sigma = np.array([s.metrics["/metrics/ins/cins_sigma_m"] for s in static_runs])
    assert np.allclose(sigma, sigma[0], rtol=1e-3) and 50.0 < sigma[0] < 1000.0
    # horizontal error of a 2-D Gaussian with total variance sigma^2: each run within 3 sigma,
    # and the RMS over the runs within a factor 2 of sigma (4 runs)
    assert np.all(final < 3.0 * sigma)
    assert 0.5 < np.sqrt(np.mean(final**2)) / sigma[0] < 2.0
    for s in static_runs:
        assert s.metrics["/metrics/ins/free_inertial_s"] == pytest.approx(50.0, abs=0.1)
        t, err, _ = s.series["/ins/cins_error_m"]
        assert err[0] < 1e-6 and err[-1] == pytest.approx(s.metrics["/metrics/ins/cins_final_m"],
                                                          rel=0.05)
        assert "/world/ins" in s.series and "/map/ins" in s.series


def test_eins_is_a_tenth_of_cins(static_runs):
    for s in static_runs:
        assert s.metrics["/metrics/ins/eins_rms_m"] <= 0.1 * s.metrics["/metrics/ins/cins_rms_m"]
        assert s.events("ins: static alignment over 10 s, then 50 s free inertial (C-INS, E-INS)")


def test_not_run_on_a_moving_recording(tmp_path):
    path = tmp_path / "walk.mcap"
    assert main(["simulate", "pocket-walk", "-o", str(path), "--duration", "60"]) == 0
    sink = run_stages(path, stages.ALL)
    assert not any(k.startswith("/metrics/ins/") for k in sink.metrics)
