""""Required signal duration" Monte Carlo of thesis Fig. 2.21 (and the overall time of Fig. 2.22).

Experiment: one PRN's search grid of ``n_cells`` cells; every dwell of ``Tp`` adds to each cell
``|Y|²/σn²`` — χ²(2) noise, and for the correct cell ``|√λ1 + w|²`` with
``λ1 = 2·(C/N0)·Tp`` (the normalisation of :mod:`estimators.acquisition.detection`). After
``k`` dwells the receiver takes the **maximum** cell; acquisition succeeds when it is the correct
cell and exceeds the threshold of ``Pfa`` (χ² with 2k d.o.f., Pfa of the whole grid or of one
cell, ``pfa_scope``); otherwise one more dwell is added. The signal duration needed is ``k·Tp``.

Two implementations:

* :func:`required_duration_full_grid` simulates every cell (exact, affordable only for small grids
  or few trials) — the validation reference.
* :func:`required_duration_semi_analytic` simulates the correct cell's path exactly and, at each
  dwell where it is above the threshold, draws the event "all ``n_cells − 1`` noise cells are
  below it" from the exact distribution of their maximum, ``F_χ²(2k)(S)^(n−1)`` — independent
  from dwell to dwell (the approximation: the real noise maxima of successive dwells are
  correlated). With a grid-wide Pfa the noise maximum rarely matters (it exceeds the threshold with
  probability Pfa); with a per-cell Pfa it is what sets the result. Validated against the full
  grid in tests/test_acquisition.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from estimators.acquisition.detection import cell_pfa


def _cell_probability(pfa: float, n_cells: int, pfa_scope: str) -> float:
    if pfa_scope == "grid":
        return cell_pfa(pfa, n_cells)
    if pfa_scope == "cell":
        return float(pfa)
    raise ValueError("pfa_scope must be 'grid' or 'cell'")


def thresholds_per_dwell(pfa: float, n_cells: int, max_dwells: int,
                         pfa_scope: str = "grid") -> np.ndarray:
    """Normalised thresholds after k = 1..max_dwells non-coherent dwells (χ²(2k) quantiles)."""
    p = _cell_probability(pfa, n_cells, pfa_scope)
    k = np.arange(1, max_dwells + 1)
    return stats.chi2.isf(p, 2 * k)


def required_duration_semi_analytic(
    cn0_dbhz: float,
    coherent_ms: float,
    n_cells: int,
    rng: np.random.Generator,
    trials: int = 10_000,
    pfa: float = 1e-5,
    pfa_scope: str = "grid",
    max_duration_s: float = 60.0,
    chunk_dwells: int = 256,
    thresholds: np.ndarray | None = None,
) -> np.ndarray:
    """Signal duration (s) each of ``trials`` acquisitions needed; ``inf`` beyond
    ``max_duration_s``. ``thresholds`` may pass precomputed :func:`thresholds_per_dwell`."""
    tp_s = coherent_ms * 1e-3
    max_dwells = int(np.ceil(max_duration_s / tp_s))
    th = thresholds if thresholds is not None else thresholds_per_dwell(
        pfa, n_cells, max_dwells, pfa_scope)
    if th.size < max_dwells:
        raise ValueError("thresholds shorter than the maximum number of dwells")
    amp = np.sqrt(2.0 * 10 ** (cn0_dbhz / 10) * tp_s)  # √λ1 per component (unit noise)
    need = np.full(trials, np.inf)
    active = np.arange(trials)
    s_prev = np.zeros(trials)
    k0 = 0
    while active.size and k0 < max_dwells:
        kc = min(chunk_dwells, max_dwells - k0)
        re = rng.standard_normal((active.size, kc)) + amp
        im = rng.standard_normal((active.size, kc))
        s = s_prev[:, None] + np.cumsum(re * re + im * im, axis=1)
        above = s > th[k0: k0 + kc][None, :]
        rows, cols = np.nonzero(above)
        success = np.zeros_like(above)
        if rows.size:
            dof = 2.0 * (k0 + cols + 1)
            log_f = stats.chi2.logcdf(s[rows, cols], dof)
            log_u = np.log(rng.random(rows.size))
            success[rows, cols] = log_u < (n_cells - 1) * log_f
        first = np.where(success.any(axis=1), np.argmax(success, axis=1), -1)
        done = first >= 0
        need[active[done]] = (k0 + first[done] + 1) * tp_s
        s_prev = s[~done, -1]
        active = active[~done]
        k0 += kc
    return need


def required_duration_full_grid(
    cn0_dbhz: float,
    coherent_ms: float,
    n_cells: int,
    rng: np.random.Generator,
    trials: int = 200,
    pfa: float = 1e-5,
    pfa_scope: str = "grid",
    max_duration_s: float = 10.0,
) -> np.ndarray:
    """Same experiment with every cell simulated (cell 0 holds the signal). Memory
    ``trials × n_cells`` floats; use for validation on small grids."""
    tp_s = coherent_ms * 1e-3
    max_dwells = int(np.ceil(max_duration_s / tp_s))
    th = thresholds_per_dwell(pfa, n_cells, max_dwells, pfa_scope)
    amp = np.sqrt(2.0 * 10 ** (cn0_dbhz / 10) * tp_s)
    need = np.full(trials, np.inf)
    acc = np.zeros((trials, n_cells))
    active = np.ones(trials, dtype=bool)
    for k in range(max_dwells):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        re = rng.standard_normal((idx.size, n_cells))
        im = rng.standard_normal((idx.size, n_cells))
        re[:, 0] += amp
        acc[idx] += re * re + im * im
        best = np.argmax(acc[idx], axis=1)
        ok = (best == 0) & (acc[idx, 0] > th[k])
        need[idx[ok]] = (k + 1) * tp_s
        active[idx[ok]] = False
    return need


@dataclass
class DurationStatistics:
    """Summary of required signal durations (s): mean/median/90 % over the trials that
    acquired within the limit, and the fraction that did (``acquired``)."""

    mean_s: float
    median_s: float
    p90_s: float
    acquired: float


def duration_statistics(durations_s: np.ndarray) -> DurationStatistics:
    """Mean, median and 90th percentile of the finite durations, and the acquired fraction."""
    d = np.asarray(durations_s, dtype=float)
    ok = np.isfinite(d)
    if not ok.any():
        return DurationStatistics(np.inf, np.inf, np.inf, 0.0)
    return DurationStatistics(float(d[ok].mean()), float(np.median(d[ok])),
                              float(np.percentile(d[ok], 90)), float(ok.mean()))


def empirical_cdf(durations_s: np.ndarray, grid_s: np.ndarray) -> np.ndarray:
    """P(duration ≤ t) for each t of ``grid_s`` (trials beyond the limit count as never)."""
    d = np.sort(np.asarray(durations_s, dtype=float))
    return np.searchsorted(d, grid_s, side="right") / d.size


def overall_acquisition_time_s(
    durations_s: np.ndarray | float,
    coherent_ms: float,
    processing_s_per_dwell: float,
    pipelined: bool = False,
) -> np.ndarray | float:
    """Fig. 2.22: signal duration plus processing. ``processing_s_per_dwell`` is the measured time
    to process one dwell of one PRN's grid. Sequential: ``k·(Tp + t_proc)``; pipelined
    (processing one dwell while the next is captured): ``k·max(Tp, t_proc)``."""
    tp_s = coherent_ms * 1e-3
    dwells = np.asarray(durations_s, dtype=float) / tp_s
    per = max(tp_s, processing_s_per_dwell) if pipelined else tp_s + processing_s_per_dwell
    return dwells * per
