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
  grid in tests/test_acquisition.py. Compiled (numba) and split over threads: the Fig. 2.21
  table (14 C/N0 × 3 Tp × 10 000 trials, ≈ 0.5 G dwells) takes ≈ 5 s.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np
from scipy import stats

from estimators.acquisition.detection import cell_pfa
from estimators.acquisition.search import (
    AcquisitionConfig,
    ParallelCodeSearch,
    SearchWindow,
    acquire,
)
from estimators.gnss.if_signal import SatelliteSignal, synthesize_if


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
    thresholds: np.ndarray | None = None,
    workers: int = 2,
) -> np.ndarray:
    """Signal duration (s) each of ``trials`` acquisitions needed; ``inf`` beyond
    ``max_duration_s``. ``thresholds`` may pass precomputed :func:`thresholds_per_dwell`.

    Per trial the signal cell's path ``S_k = Σ_{i≤k} |√λ1 + w_i|²`` is drawn dwell by dwell
    (compiled loop, two normals per dwell). At a dwell where ``S_k`` exceeds the threshold the
    noise maximum is drawn from its exact law: success when ``u < F_χ²(2k)(S_k)^(n−1)``
    (``u`` uniform). ``F`` is monotone, so ``u < F(th_k)^(n−1)`` — the complement has
    probability ≈ Pfa for a grid-wide Pfa — decides most dwells without evaluating ``F``; the
    others evaluate ``log F`` exactly (regularised incomplete gamma). Trials are split into
    ``workers`` chunks with generators spawned from ``rng`` (deterministic for a given ``rng``
    state and ``workers``) run on as many threads."""
    tp_s = coherent_ms * 1e-3
    max_dwells = int(np.ceil(max_duration_s / tp_s - 1e-9))
    th = thresholds if thresholds is not None else thresholds_per_dwell(
        pfa, n_cells, max_dwells, pfa_scope)
    if th.size < max_dwells:
        raise ValueError("thresholds shorter than the maximum number of dwells")
    th = np.ascontiguousarray(th[:max_dwells], dtype=np.float64)
    k = np.arange(1, max_dwells + 1)
    with np.errstate(divide="ignore"):
        log_q = (n_cells - 1) * stats.chi2.logcdf(th, 2 * k)  # lower bound of log P(success)
    amp = float(np.sqrt(2.0 * 10 ** (cn0_dbhz / 10) * tp_s))  # √λ1 per component (unit noise)
    n_chunks = max(1, min(int(workers), int(trials)))
    gens = rng.spawn(n_chunks)
    bounds = np.linspace(0, trials, n_chunks + 1).astype(int)
    dwells = np.empty(trials, dtype=np.int64)

    def run(i):
        _first_success(gens[i], amp, th, log_q, float(n_cells - 1),
                       dwells[bounds[i]: bounds[i + 1]])

    if n_chunks > 1:
        with ThreadPoolExecutor(n_chunks) as pool:
            list(pool.map(run, range(n_chunks)))
    else:
        run(0)
    return np.where(dwells > 0, dwells * tp_s, np.inf)


@numba.njit(cache=True, nogil=True)
def _log_gamma_p(a, x):  # pragma: no cover - compiled
    """log of the regularised lower incomplete gamma ``P(a, x)`` (series for x < a + 1, Lentz
    continued fraction of ``Q`` otherwise; relative accuracy ≈ 1e-14)."""
    if x <= 0.0:
        return -np.inf
    log_pref = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:
        term = 1.0 / a
        total = term
        ap = a
        for _ in range(100_000):
            ap += 1.0
            term *= x / ap
            total += term
            if term < total * 1e-16:
                break
        return log_pref + math.log(total)
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 100_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        if abs(d) < tiny:
            d = tiny
        c = b + an / c
        if abs(c) < tiny:
            c = tiny
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    q = math.exp(log_pref + math.log(h))
    return math.log1p(-q) if q < 1.0 else -np.inf


@numba.njit(cache=True, nogil=True)
def _first_success(gen, amp, th, log_q, n_other, out):  # pragma: no cover - compiled
    """Dwell count (1-based; 0 = never within ``th.size``) of the first success per trial."""
    n_dwells = th.size
    for i in range(out.size):
        s = 0.0
        res = 0
        for k in range(n_dwells):
            re = gen.standard_normal() + amp
            im = gen.standard_normal()
            s += re * re + im * im
            if s > th[k]:
                lu = math.log(gen.random())
                if lu < log_q[k] or lu < n_other * _log_gamma_p(k + 1.0, 0.5 * s):
                    res = k + 1
                    break
        out[i] = res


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


@dataclass
class TrialStats:
    """Outcome of :func:`detection_trials`: ``cell_pd`` fraction of trials whose true cell is
    above the threshold, ``success_rate`` detected with code phase within ±0.5 chip and Doppler
    within half a bin, ``n_cells`` of the grid, per-detection code error (chips) and Doppler
    error (Hz), and the mean search time (s, wall)."""

    cell_pd: float
    success_rate: float
    n_cells: int
    chip_errors: np.ndarray
    doppler_errors_hz: np.ndarray
    search_s: float


def detection_trials(cn0_dbhz: float, tp_ms: int, noncoherent: int, halfwidth_hz: float,
                     sample_rate_hz: float, trials: int, rng: np.random.Generator,
                     prn: int = 5) -> TrialStats:
    """Seeded end-to-end acquisition trials on synthetic IF, to measure Pd against theory.

    Each trial: one PRN at a random whole-sample code phase and a random Doppler bin centre (no
    straddle loss, so the theory's λ = 2·M·(C/N0)·Tp applies), random carrier phase, no data,
    in unit complex noise; searched over centre 0 ± ``halfwidth_hz`` at 1/(2·Tp) steps with
    Pfa 1e-3 of the grid."""
    fs = sample_rate_hz
    step = 1 / (2 * tp_ms * 1e-3)
    per_ms = int(round(fs * 1e-3))
    cfg = AcquisitionConfig(coherent_ms=tp_ms, noncoherent=noncoherent, pfa=1e-3, refine=False,
                            window=SearchWindow(0.0, halfwidth_hz, step), xcorr_protection=False)
    eng = ParallelCodeSearch(fs, tp_ms, prns=[prn])
    cell_hits = ok = n_cells = 0
    chip_errs, dop_errs, t_search = [], [], 0.0
    n_bins = int(halfwidth_hz // step)
    try:
        for _ in range(trials):
            k = int(rng.integers(0, per_ms))
            fd = float(step * rng.integers(-n_bins, n_bins + 1))
            sat = SatelliteSignal(prn=prn, cn0_dbhz=cn0_dbhz, code_phase_samples=k,
                                  doppler_hz=fd, carrier_phase_rad=rng.uniform(0, 6.3),
                                  data=False, code_doppler=False)
            x = synthesize_if([sat], fs, tp_ms * noncoherent * per_ms, rng)
            t0 = time.perf_counter()
            r = acquire(x, fs, [prn], config=cfg, engine=eng)[0]
            t_search += time.perf_counter() - t0
            n_cells = r.n_cells
            d = int(np.argmin(np.abs(r.doppler_bins_hz - fd)))
            cell_hits += r.grid[d, k] > r.threshold
            lag = ((r.code_phase_samples - k + per_ms // 2) % per_ms) - per_ms // 2
            chip = abs(lag) * 1.023e6 / fs
            ok += r.detected and chip <= 0.5 and abs(r.doppler_hz - fd) <= step / 2
            if r.detected:
                chip_errs.append(chip)
                dop_errs.append(abs(r.doppler_hz - fd))
    finally:
        eng.close()
    return TrialStats(cell_hits / trials, ok / trials, n_cells, np.array(chip_errs),
                      np.array(dop_errs), t_search / trials)
