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


def test_time_reversed_state_flips_the_bias_rate_only():
    from estimators.hybrid import HeadingSpeedState, PedestrianHybridEkf

    cov = np.arange(36.0).reshape(6, 6)
    cov = cov + cov.T
    st = HeadingSpeedState(0.1, 0.002, -0.05, np.array([0.3, 0.4, 0.05]), cov)
    rev = st.time_reversed()
    assert (rev.bias_rad, rev.bias_rate_radps, rev.offset_rad) == (0.1, -0.002, -0.05)
    sign = np.array([1, -1, 1, 1, 1, 1])
    np.testing.assert_array_equal(rev.cov, cov * np.outer(sign, sign))
    np.testing.assert_array_equal(rev.time_reversed().cov, cov)
    ekf = PedestrianHybridEkf(HybridSettings(), (0.0, 0.0), np.array([0.2, 0.2, 0.2]),
                              state=st)
    assert (ekf.b, ekf.d, ekf.o) == (0.1, 0.002, -0.05)
    np.testing.assert_array_equal(ekf.c, st.coefficients)
    np.testing.assert_array_equal(ekf.P[2:8, 2:8], cov)
    np.testing.assert_array_equal(ekf.state().cov, cov)


def test_seeded_backward_run_bridges_an_outage_near_the_end():
    """GPS for 200 s, a 70 s outage, then 30 s of GPS: the backward run alone has 30 s to
    learn the heading drift and the speed coefficients before the outage; started from the
    forward run's final states it bridges the outage from its end much better (measured over
    seeds 0–5: backward max error 0.25–0.64 × the unseeded one, combined 3.9 → 2.9 m mean)."""
    worst_ratio, combined = 0.0, {True: [], False: []}
    for seed in range(6):
        inp, epochs, north, east = _walk(seed, duration_s=300.0, outage=(200.0, 270.0),
                                         tau_s=30.0)
        s = HybridSettings()
        fwd = run_hybrid(inp, s, epochs, 0, (north[0], east[0]))
        assert fwd.final_state is not None
        out = (inp.t_s > 200) & (inp.t_s < 270)
        back = {}
        for seeded in (True, False):
            sm = smooth(inp, s, epochs, 0, fwd, seed_backward=seeded)
            b = sm.backward
            back[seeded] = np.hypot(b.north_m[::-1] - north, b.east_m[::-1] - east)[out].max()
            combined[seeded].append(np.hypot(sm.north_m - north, sm.east_m - east)[out].max())
        worst_ratio = max(worst_ratio, back[True] / back[False])
    assert worst_ratio < 0.7, worst_ratio
    assert np.mean(combined[True]) < 0.9 * np.mean(combined[False]), combined
