"""Shared stochastic processes and device clocks against their own definitions."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.sim.clock_model import ClockSettings, simulate_clock
from estimators.sim.processes import (
    allan_deviation,
    gauss_markov,
    gauss_markov_allan_variance,
    gauss_markov_coefficients,
    random_walk,
    white_noise,
    white_noise_allan_variance,
)


def test_gauss_markov_exact_discretisation():
    phi, q = gauss_markov_coefficients(0.5, 2.0, 10.0)
    assert phi == pytest.approx(np.exp(-0.05))
    assert q == pytest.approx(2.0 * np.sqrt(1.0 - np.exp(-0.1)))


def test_gauss_markov_std_and_correlation_time():
    rng = np.random.default_rng(1)
    dt, sigma, tau = 1.0, 3.0, 20.0
    x = gauss_markov(400_000, dt, sigma, tau, rng)
    assert np.std(x) == pytest.approx(sigma, rel=0.05)
    lag = int(tau / dt)
    r = np.mean(x[:-lag] * x[lag:]) / np.mean(x * x)
    assert r == pytest.approx(np.exp(-1.0), abs=0.03)


def test_gauss_markov_time_varying_level_without_transient():
    rng = np.random.default_rng(2)
    n = 200_000
    sigma = np.where(np.arange(n) < n // 2, 1.0, 4.0)
    x = gauss_markov(n, 1.0, sigma, 5.0 * np.ones(n), rng)
    assert np.std(x[: n // 2]) == pytest.approx(1.0, rel=0.05)
    assert np.std(x[n // 2 :]) == pytest.approx(4.0, rel=0.05)
    assert abs(x[n // 2] / x[n // 2 - 1]) == pytest.approx(4.0, rel=1.0)  # rescaled, not reset


def test_random_walk_and_white_noise_densities():
    rng = np.random.default_rng(3)
    rw = random_walk(3601, 1.0, 0.5, rng, size=(4000,))
    assert np.std(rw[-1]) == pytest.approx(0.5 * 60.0, rel=0.05)
    wn = white_noise(100_000, 0.01, 0.2, rng)
    assert np.std(wn) == pytest.approx(0.2 / np.sqrt(0.01), rel=0.02)
    taus, adev = allan_deviation(wn, 0.01, [0.1, 1.0, 10.0])
    np.testing.assert_allclose(adev, np.sqrt(white_noise_allan_variance(taus, 0.2)), rtol=0.1)


def test_gauss_markov_allan_variance_formula_matches_simulation():
    rng = np.random.default_rng(4)
    x = gauss_markov(2_000_000, 1.0, 1.0, 50.0, rng, size=(2,))
    taus, adev = allan_deviation(x, 1.0, [5.0, 50.0, 100.0, 300.0])
    theory = np.sqrt(gauss_markov_allan_variance(taus, 1.0, 50.0))
    np.testing.assert_allclose(adev.mean(axis=1), theory, rtol=0.1)


def test_same_seed_same_arrays():
    a = gauss_markov(1000, 0.1, 1.0, 3.0, np.random.default_rng(7), size=(3,))
    b = gauss_markov(1000, 0.1, 1.0, 3.0, np.random.default_rng(7), size=(3,))
    np.testing.assert_array_equal(a, b)


def test_clock_offset_bound_jitter_and_monotonic():
    t = np.arange(0, 600, 0.01)
    for seed in range(20):
        clk = simulate_clock(t, ClockSettings(), np.random.default_rng(seed))
        assert abs(clk.offset_s) <= 0.010
        assert np.all(np.diff(clk.stamp_s) > 0)
        assert np.all(np.diff(clk.receive_s) >= 0)
        assert np.all(clk.receive_s - t >= 0.005)
        resid = clk.stamp_s - t - clk.offset_s - clk.drift_ppm * 1e-6 * t
        assert np.std(resid) == pytest.approx(0.0002, rel=0.05)
