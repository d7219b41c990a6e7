"""Two-filter smoother of the pedestrian hybrid (estimators/hybrid/smoother.py): the reversal is
exact, the combination is the covariance-weighted mean with the ω = ½ intersection covariance,
and on a synthetic 100 s outage the combined track beats the forward filter inside the outage
while its σ still covers its error."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.hybrid import HybridSettings, run_hybrid
from estimators.hybrid.smoother import combine, reversed_epochs, reversed_inputs, smooth
from tests.test_hybrid_ekf import _walk


def test_reversal_is_an_involution():
    inp, epochs, _n, _e = _walk(1, duration_s=60.0, outage=(20.0, 30.0))
    twice = reversed_inputs(reversed_inputs(inp))
    np.testing.assert_allclose(twice.t_s, inp.t_s, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (twice.psi_primary_rad
                                                     - inp.psi_primary_rad))), 0, atol=1e-12)
    np.testing.assert_array_equal(twice.walking, inp.walking)
    t0, t1 = 0, int(round(inp.t_s[-1] * 1e9))
    back = reversed_epochs(reversed_epochs(epochs, t0, t1), t0, t1)
    assert [e.t_ns for e in back] == [e.t_ns for e in epochs]
    np.testing.assert_array_equal(back[3].vel_ne_mps, epochs[3].vel_ne_mps)
    rev = reversed_epochs(epochs, t0, t1)
    assert rev[0].t_ns == t1 - epochs[-1].t_ns and np.all(np.diff([e.t_ns for e in rev]) > 0)


def test_combination_weights_by_covariance():
    x_f, x_b = np.array([[0.0, 0.0], [1.0, 1.0], [np.nan, np.nan]]), np.array(
        [[2.0, 4.0], [np.nan, np.nan], [5.0, 6.0]])
    p_f = np.array([np.eye(2), np.eye(2), np.eye(2)])
    p_b = np.array([np.diag([1.0, 3.0]), np.eye(2), 2 * np.eye(2)])
    x, p = combine(x_f, p_f, x_b, p_b)
    np.testing.assert_allclose(x[0], [1.0, 1.0])  # north: equal weights; east: 3:1
    np.testing.assert_allclose(p[0], 2 * np.diag([0.5, 0.75]))  # intersection, ω = ½
    np.testing.assert_allclose(x[1], [1.0, 1.0])  # only the forward
    np.testing.assert_allclose(x[2], [5.0, 6.0])  # only the backward
    np.testing.assert_allclose(p[2], 2 * np.eye(2))


@pytest.mark.parametrize("model,tau_s", [("white", None), ("gauss_markov", 30.0)])
def test_smoothed_track_beats_the_forward_filter_through_an_outage(model, tau_s):
    inp, epochs, north, east = _walk(5, tau_s=tau_s)
    s = HybridSettings(gps_error_model=model)
    fwd = run_hybrid(inp, s, epochs, 0, (north[0], east[0]))
    sm = smooth(inp, s, epochs, 0, fwd)
    t = inp.t_s
    out = (t > 150) & (t < 250)
    e_f = np.hypot(fwd.north_m - north, fwd.east_m - east)
    e_s = np.hypot(sm.north_m - north, sm.east_m - east)
    assert np.isfinite(e_s).all()
    assert e_s[out].max() < 0.75 * e_f[out].max()
    assert np.percentile(e_s, 95) <= np.percentile(e_f, 95)
    sigma = np.sqrt(sm.cov_ne_m2[:, 0, 0] + sm.cov_ne_m2[:, 1, 1])
    assert np.mean(e_s <= 3 * sigma) >= 0.9
