"""Detection theory (χ² thresholds, non-central χ² Pd, eq. 2.14) against Monte Carlo."""

import numpy as np
import pytest
from scipy import stats

from estimators.acquisition import detection


def _cells(rng, n, m, lam_per_sum=0.0):
    re = rng.standard_normal((n, m)) + np.sqrt(lam_per_sum / 2)
    im = rng.standard_normal((n, m)) + np.sqrt(lam_per_sum / 2)
    return np.sum(re**2 + im**2, axis=1)  # T/σn² with σn² = 1 per component


@pytest.mark.parametrize("m", [1, 4, 20])
def test_threshold_gives_per_cell_false_alarm(m):
    rng = np.random.default_rng(10 + m)
    t = _cells(rng, 200_000, m)
    th = detection.threshold(1e-2, m)  # per cell
    measured = np.mean(t > th)
    assert 0.0085 < measured < 0.0115
    assert detection.false_alarm_probability(th, m) == pytest.approx(1e-2, rel=1e-9)


def test_grid_pfa_conversion():
    p = detection.cell_pfa(1e-3, 164_000)
    assert p == pytest.approx(1e-3 / 164_000, rel=1e-3)
    assert detection.grid_pfa(p, 164_000) == pytest.approx(1e-3, rel=1e-9)
    # a grid of 1000 independent cells: max exceeds the grid threshold in ≈ 5 % of grids
    rng = np.random.default_rng(3)
    th = detection.threshold(0.05, 2, n_cells=1000)
    maxima = np.array([_cells(rng, 1000, 2).max() for _ in range(2000)])
    assert 0.035 < np.mean(maxima > th) < 0.065


@pytest.mark.parametrize("cn0,tp,m", [(30.0, 0.001, 50), (25.0, 0.01, 5), (40.0, 0.001, 2)])
def test_pd_matches_noncentral_chi2_monte_carlo(cn0, tp, m):
    rng = np.random.default_rng(int(cn0 * 10 + m))
    lam = detection.noncentrality(cn0, tp, m)
    assert lam == pytest.approx(2 * m * 10 ** (cn0 / 10) * tp)
    t = _cells(rng, 40_000, m, lam / m)
    th = detection.threshold(1e-3, m, 10_000)
    pd_theory = detection.detection_probability(cn0, tp, m, 1e-3, 10_000)
    assert np.mean(t > th) == pytest.approx(pd_theory, abs=0.01)


def test_losses_and_required_cn0():
    assert detection.code_correlation(0.5) == 0.5
    assert detection.noncentrality(40, 0.001, 1, 0.0, 500.0) == pytest.approx(
        detection.noncentrality(40, 0.001, 1) * np.sinc(0.5) ** 2)
    c = detection.required_cn0_dbhz(0.9, 0.001, 1, 1e-3, 164_000)
    assert detection.detection_probability(c, 0.001, 1, 1e-3, 164_000) == pytest.approx(0.9)
    # thesis: at 30 dB-Hz about 80–100 one-ms sums are needed for Pd ≈ 0.9
    pd80 = detection.detection_probability(30, 0.001, 80, 1e-3, 164_000)
    pd100 = detection.detection_probability(30, 0.001, 100, 1e-3, 164_000)
    assert pd80 < 0.95 and pd100 > 0.85
    assert np.isnan(detection.cn0_from_metric(1.0, 0.001, 1))
    assert detection.cn0_from_metric(2 + 2 * 1e4 * 1e-3, 0.001, 1) == pytest.approx(40.0)


def test_mean_acquisition_time_matches_serial_search_simulation():
    """Eq. 2.14 against a simulated circular single-dwell serial search."""
    rng = np.random.default_rng(7)
    q, pd, pfa, dwell, penalty = 50, 0.7, 0.02, 0.02, 1.0
    times = []
    for _ in range(4000):
        pos = rng.integers(q)
        t, cell = 0.0, rng.integers(q)  # random start cell, circular search
        while True:
            t += dwell
            if cell == pos:
                if rng.random() < pd:
                    break
            elif rng.random() < pfa:
                t += penalty
            cell = (cell + 1) % q
        times.append(t)
    theory = detection.mean_acquisition_time_serial(pd, pfa, q, dwell, penalty)
    assert np.mean(times) == pytest.approx(theory, rel=0.05)


def test_peak_to_second_peak():
    g = np.ones((3, 100))
    g[1, 40] = 10.0
    g[1, 41] = 8.0  # inside the ±2 exclusion
    g[0, 80] = 4.0
    ratio, second = detection.peak_to_second_peak(g, (1, 40), 2)
    assert ratio == pytest.approx(2.5) and second == (0, 80)
    assert stats.chi2.mean(2) == 2
