"""Detection statistics of GPS C/A acquisition (THESIS_NOTES §1.1; thesis §2.2.2, §2.2.3.3).

Normalisation used throughout navscope: the coherent correlation of one cell over ``Tp`` seconds
is ``Y = I + jQ``; with noise of variance ``σn²`` **per component** (``E|Y_noise|² = 2σn²``) the
statistic of ``M`` non-coherent sums is ``T = Σ_m |Y_m|²`` and the *normalised metric*
``T/σn²`` is

* H0 (no signal in the cell): χ² with ``2M`` degrees of freedom (mean ``2M``);
* H1: non-central χ²(2M, λ) with ``λ = 2·M·(C/N0)·Tp·R²(ετ)·sinc²(Δf·Tp)``, C/N0 linear in Hz,
  ``R(ε) = max(0, 1 − |ε|)`` the ideal C/A autocorrelation at residual delay ε chips,
  ``sinc`` normalised (``np.sinc``) — derived in :mod:`estimators.gnss.if_signal` from the
  signal model (``|N·A|²/σn² = 2·(C/N0)·Tp`` per coherent sum) and verified by Monte Carlo in
  tests/test_detection.py.

False-alarm probabilities are given for **one PRN's whole search grid** (as gnss-sdr): the
per-cell probability is ``1 − (1 − Pfa)^(1/cells)`` (cells treated as independent).
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, stats


def cell_pfa(pfa_grid: float, n_cells: int) -> float:
    """Per-cell false-alarm probability giving ``pfa_grid`` over ``n_cells`` independent cells:
    ``1 − (1 − Pfa)^(1/n_cells)`` (computed without cancellation)."""
    if not 0.0 < pfa_grid < 1.0:
        raise ValueError("false-alarm probability must be in (0, 1)")
    return float(-np.expm1(np.log1p(-pfa_grid) / max(int(n_cells), 1)))


def grid_pfa(pfa_cell: float, n_cells: int) -> float:
    """False-alarm probability of a grid of ``n_cells`` cells of per-cell probability
    ``pfa_cell``: ``1 − (1 − p)^cells``."""
    return float(-np.expm1(int(n_cells) * np.log1p(-pfa_cell)))


def threshold(pfa_grid: float, n_noncoherent: int, n_cells: int = 1) -> float:
    """Threshold on the normalised metric ``T/σn²`` (χ² with 2M d.o.f.) for a false-alarm
    probability ``pfa_grid`` over ``n_cells`` cells (``n_cells=1``: per-cell threshold)."""
    return float(stats.chi2.isf(cell_pfa(pfa_grid, n_cells), 2 * int(n_noncoherent)))


def false_alarm_probability(threshold_norm: float, n_noncoherent: int, n_cells: int = 1) -> float:
    """Inverse of :func:`threshold`: grid false-alarm probability of a normalised threshold."""
    p = float(stats.chi2.sf(threshold_norm, 2 * int(n_noncoherent)))
    return grid_pfa(p, n_cells)


def code_correlation(code_error_chips: np.ndarray | float) -> np.ndarray | float:
    """Ideal (infinite-bandwidth) C/A autocorrelation ``R(ε) = max(0, 1 − |ε|)``, ε in chips."""
    return np.maximum(0.0, 1.0 - np.abs(code_error_chips))


def noncentrality(
    cn0_dbhz: np.ndarray | float,
    coherent_s: float,
    n_noncoherent: int,
    code_error_chips: np.ndarray | float = 0.0,
    doppler_error_hz: np.ndarray | float = 0.0,
) -> np.ndarray | float:
    """Non-centrality ``λ = 2·M·(C/N0)·Tp·R²(ετ)·sinc²(Δf·Tp)`` of the normalised metric."""
    cn0 = 10.0 ** (np.asarray(cn0_dbhz, dtype=float) / 10.0)
    loss = code_correlation(code_error_chips) ** 2 * np.sinc(np.asarray(doppler_error_hz)
                                                               * coherent_s) ** 2
    return 2.0 * n_noncoherent * cn0 * coherent_s * loss


def detection_probability(
    cn0_dbhz: np.ndarray | float,
    coherent_s: float,
    n_noncoherent: int,
    pfa_grid: float,
    n_cells: int = 1,
    code_error_chips: np.ndarray | float = 0.0,
    doppler_error_hz: np.ndarray | float = 0.0,
) -> np.ndarray | float:
    """Pd of the signal cell: ``1 − F_ncχ²(Th; 2M, λ)`` with ``Th`` from ``pfa_grid`` over
    ``n_cells`` (``n_cells=1``: ``pfa_grid`` is per cell)."""
    th = threshold(pfa_grid, n_noncoherent, n_cells)
    lam = noncentrality(cn0_dbhz, coherent_s, n_noncoherent, code_error_chips, doppler_error_hz)
    return stats.ncx2.sf(th, 2 * n_noncoherent, np.maximum(lam, 1e-12))


def required_cn0_dbhz(
    pd: float, coherent_s: float, n_noncoherent: int, pfa_grid: float, n_cells: int = 1
) -> float:
    """C/N0 (dB-Hz) at which the signal cell reaches detection probability ``pd``."""
    def gap(c):
        return float(detection_probability(c, coherent_s, n_noncoherent, pfa_grid,
                                           n_cells)) - pd
    return float(optimize.brentq(gap, -20.0, 80.0, xtol=1e-6))


def cn0_from_metric(metric: float, coherent_s: float, n_noncoherent: int) -> float:
    """C/N0 estimate (dB-Hz) from the normalised peak metric: ``E[T/σn²] = 2M + λ`` gives
    ``C/N0 = (metric − 2M)/(2M·Tp)``; NaN when the metric is not above the noise mean."""
    excess = metric - 2.0 * n_noncoherent
    if not np.isfinite(excess) or excess <= 0:
        return float("nan")
    return float(10.0 * np.log10(excess / (2.0 * n_noncoherent * coherent_s)))


def mean_acquisition_time_serial(
    pd: np.ndarray | float,
    pfa_cell: float,
    n_cells: int,
    dwell_s: float,
    penalty_s: float = 1.0,
) -> np.ndarray | float:
    """Mean acquisition time (s) of the single-dwell serial search, eq. 2.14 (Holmes):
    ``T̄ = τd·[2 + (2 − Pd)(q − 1)(1 + K·Pfa)]/(2·Pd)`` with ``q = n_cells``, ``τd = dwell_s``
    and ``K·τd = penalty_s`` (time lost verifying a false alarm; the thesis uses 1 s)."""
    k = penalty_s / dwell_s
    pd = np.asarray(pd, dtype=float)
    return dwell_s * (2.0 + (2.0 - pd) * (n_cells - 1) * (1.0 + k * pfa_cell)) / (2.0 * pd)


def peak_to_second_peak(
    grid: np.ndarray, peak_index: tuple[int, int], exclude_samples: int
) -> tuple[float, tuple[int, int]]:
    """Ratio of the grid peak to the highest cell outside ±``exclude_samples`` code lags of the
    peak (all Doppler bins excluded there; the code axis is circular). Returns (ratio, index of
    the second peak)."""
    _, n_code = grid.shape
    k = peak_index[1]
    lags = (np.arange(-exclude_samples, exclude_samples + 1) + k) % n_code
    masked = grid.copy()
    masked[:, lags] = -np.inf
    second = np.unravel_index(int(np.argmax(masked)), grid.shape)
    value = float(masked[second])
    ratio = float(grid[peak_index]) / value if value > 0 else float("inf")
    return ratio, (int(second[0]), int(second[1]))
