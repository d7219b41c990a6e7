"""Tests of estimators.pedestrian.error_bound (thesis §3.5.6, eq. 3.43–3.47, Table 3.9)."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.pedestrian import error_bound as eb


def test_table_3_9_reproduces_thesis_magnitudes():
    b = eb.straight_walk_error_bound()
    assert b.time_s[-1] == pytest.approx(600.0)
    # thesis: ≈ 300 m (heading-rate bias) / ≈ 120 m (constant heading bias) after 10 min
    assert 270.0 < b.error_2d_rate_bias_m[-1] < 330.0
    assert 110.0 < b.error_2d_heading_bias_m[-1] < 150.0
    assert np.all(np.diff(b.error_2d_rate_bias_m) >= 0)


def test_closed_forms():
    v, sv, rate_deg_h, bias_deg = 1.3, 0.05, 360.0, 3.0
    b = eb.straight_walk_error_bound(300.0, v, sv, bias_deg, rate_deg_h, step_s=0.01)
    t = b.time_s[-1]
    np.testing.assert_allclose(b.distance_error_m[-1], sv * t)
    w = np.deg2rad(rate_deg_h) / 3600.0
    # Σ d_n sin(ω t_n) → ∫ v sin(ω t) dt = v (1 − cos ω t) / ω
    assert b.cross_track_rate_bias_m[-1] == pytest.approx(v * (1 - np.cos(w * t)) / w, rel=1e-3)
    assert b.cross_track_heading_bias_m[-1] == pytest.approx(v * t * np.sin(np.deg2rad(bias_deg)))
    np.testing.assert_allclose(b.error_2d_heading_bias_m,
                               np.hypot(b.distance_error_m, b.cross_track_heading_bias_m))
