"""Acquisition engine: gnss-sdr and PocketSDR files, FFT vs serial search, measured Pd/Pfa vs
theory on seeded synthetic signals, cross-correlation protection, the Fig. 2.21 Monte Carlo."""

import numpy as np
import pytest

from estimators.acquisition import detection, montecarlo
from estimators.acquisition.montecarlo import detection_trials
from estimators.acquisition.search import (
    AcquisitionConfig,
    ParallelCodeSearch,
    SearchWindow,
    acquire,
    doppler_bins_hz,
    serial_search,
)
from estimators.gnss.if_signal import SatelliteSignal, synthesize_if
from recorders.iffile import read_if_file

FS = 2.046e6  # 2 samples per chip keeps the seeded trials fast


def test_gnss_sdr_file(shared):
    path = shared("gnss-sdr/signal_samples/GPS_L1_CA_ID_1_Fs_4Msps_2ms.dat")
    x = read_if_file(path, "cf32", 4e6).samples
    res = acquire(x, 4e6, config=AcquisitionConfig(pfa=1e-3))
    found = [r for r in res if r.detected]
    assert [r.prn for r in found] == [1]
    r = found[0]
    assert r.code_phase_samples == 524
    assert r.doppler_hz == pytest.approx(1680.0, abs=20.0)
    assert r.doppler_coarse_hz in (1500.0, 2000.0)


def test_pocketsdr_capture_10ms(shared):
    path = shared("pocketsdr/L1_20211125_004000_12MHz_I.bin")
    x = read_if_file(path, "i8", 12e6, 0, 20).samples
    res = acquire(x, 12e6, if_freq_hz=3e6, config=AcquisitionConfig(noncoherent=10))
    found = {r.prn: r for r in res if r.detected}
    # navscope's result (reported in the benchmark next to gnss-sdr's when installed)
    assert set(found) == {2, 5, 11, 13, 15, 18, 20, 29, 30}
    assert found[5].code_phase_samples == 5612 and found[5].doppler_hz == pytest.approx(148, abs=15)
    assert all(35 < r.cn0_dbhz < 52 for r in found.values())


def test_fft_grid_equals_serial_search():
    rng = np.random.default_rng(11)
    sat = SatelliteSignal(prn=9, cn0_dbhz=48, code_phase_samples=1000, doppler_hz=750.0)
    x = synthesize_if([sat], FS, 3 * 2046, rng)
    eng = ParallelCodeSearch(FS, 1, prns=[9])
    bins = doppler_bins_hz(500.0, 500.0, 250.0)
    grid = eng.search_grids(x, {9: bins}, noncoherent=3)[9]
    lags = np.arange(990, 1010)
    idx, n_examined, stats_serial = serial_search(x, 9, FS, bins, lags, 1, 3, np.inf, 1.0,
                                                  stop_at_first=False)
    assert idx is None and n_examined == bins.size * lags.size
    assert np.allclose(stats_serial.reshape(bins.size, lags.size), grid[:, lags], rtol=2e-3)
    # a finite threshold stops the serial search at the first cell above it (the signal cell)
    row = grid[3, lags]  # bin 3 = 750 Hz
    th = 0.5 * row.max()
    expected = lags[int(np.argmax(row > th))]
    first, n_examined, _ = serial_search(x, 9, FS, [750.0], lags, 1, 3, th, 1.0)
    assert lags[first] == expected and n_examined == first + 1
    assert abs(lags[int(np.argmax(row))] - 1000) <= 1


def _trials(cn0, tp, m, n_trials, seed, halfwidth, fs=FS):
    """(cell Pd, acquisition success rate, n_cells) of seeded trials
    (:func:`estimators.acquisition.montecarlo.detection_trials`)."""
    r = detection_trials(cn0, tp, m, halfwidth, fs, n_trials, np.random.default_rng(seed))
    return r.cell_pd, r.success_rate, r.n_cells


@pytest.mark.parametrize("cn0,tp,m,halfwidth,fs,trials", [
    (45.0, 1, 1, 2000.0, FS, 400),
    (30.0, 10, 10, 100.0, 1.023e6, 200),
    # 22 dB-Hz: the smallest M at Tp = 20 ms with theory Pd ≥ 0.9 (0.93), so that a wrong
    # statistic shows; 1 sample per chip (whole-sample delays align exactly with a lag). Fewer
    # trials to keep the suite fast; benchmarks/report_acquisition.py runs 400 of each.
    (22.0, 20, 13, 50.0, 1.023e6, 120),
])
def test_measured_pd_matches_theory(cn0, tp, m, halfwidth, fs, trials):
    pd_cell, pd_acq, n_cells = _trials(cn0, tp, m, trials, int(cn0), halfwidth, fs)
    theory = float(detection.detection_probability(cn0, tp * 1e-3, m, 1e-3, n_cells))
    assert theory >= 0.9  # the configuration the theory recommends
    assert pd_cell == pytest.approx(theory, abs=0.05)
    assert pd_acq == pytest.approx(theory, abs=0.05)


def test_false_alarm_rate_within_factor_two():
    rng = np.random.default_rng(99)
    design = 0.1
    eng = ParallelCodeSearch(FS, 1, prns=[12])
    for model in ("chi2", "fitted"):
        cfg = AcquisitionConfig(pfa=design, refine=False, window=SearchWindow(0, 1000, 500),
                                noise_model=model, xcorr_protection=False)
        hits = sum(acquire(synthesize_if([], FS, 2046, rng), FS, [12], config=cfg,
                           engine=eng)[0].detected for _ in range(400))
        assert design / 2 <= hits / 400 <= 2 * design, model


def test_cross_correlation_protection():
    """A 58 dB-Hz PRN 1 puts −24 dB side-lobes into the grid of an absent PRN 2."""
    rng = np.random.default_rng(4)
    strong = SatelliteSignal(prn=1, cn0_dbhz=58.0, code_phase_samples=700, doppler_hz=1000.0,
                             data=False)
    x = synthesize_if([strong], FS, 10 * 2046, rng)
    win = SearchWindow(1000.0, 1000.0, 500.0)
    # pure χ² noise model, so that only the explicit protection acts
    unprotected = AcquisitionConfig(noncoherent=10, window=win, noise_model="chi2",
                                    xcorr_protection=False)
    raw = {r.prn: r for r in acquire(x, FS, [1, 2], config=unprotected)}
    assert raw[1].detected and raw[2].detected  # the side-lobe passes the χ² test alone
    cfg = AcquisitionConfig(noncoherent=10, window=win, noise_model="chi2")
    prot = {r.prn: r for r in acquire(x, FS, [1, 2], config=cfg)}
    assert prot[1].detected and abs(prot[1].code_phase_samples - 700) <= 1
    assert not prot[2].detected and prot[2].cross_correlation_of == 1
    # the default (fitted) noise model sees the side-lobe structure in the grid's variance
    default = {r.prn: r for r in acquire(x, FS, [1, 2],
                                         config=AcquisitionConfig(noncoherent=10, window=win))}
    assert default[1].detected and not default[2].detected


def test_bit_aware_search_recovers_energy_across_bit_edge():
    rng = np.random.default_rng(8)
    sat = SatelliteSignal(prn=20, cn0_dbhz=33.0, code_phase_samples=77, doppler_hz=0.0,
                          nav_bits=[1, -1, 1, -1], bit_offset_ms=10, code_doppler=False)
    x = synthesize_if([sat], FS, 3 * 20 * 2046, rng)
    win = SearchWindow(0.0, 50.0, 25.0)
    plain = acquire(x, FS, [20], config=AcquisitionConfig(coherent_ms=20, noncoherent=2,
                                                           window=win))[0]
    aware = acquire(x, FS, [20], config=AcquisitionConfig(coherent_ms=20, noncoherent=2,
                                                           window=win, bit_aware=True))[0]
    assert aware.bit_offset_ms == 10 and aware.detected and aware.code_phase_samples == 77
    # without alignment each 20-ms block straddles a bit edge: the energy splits into the
    # neighbouring Doppler bins (±25 Hz) and the peak drops by ≈ 40 %
    assert plain.doppler_coarse_hz != 0.0
    assert aware.metric > 1.4 * plain.metric


def test_semi_analytic_duration_matches_full_grid():
    for scope, pfa in (("grid", 1e-5), ("cell", 1e-3)):
        kw = dict(cn0_dbhz=25.0, coherent_ms=10, n_cells=1000, pfa=pfa, pfa_scope=scope)
        full = montecarlo.required_duration_full_grid(rng=np.random.default_rng(1), trials=300,
                                                      max_duration_s=2.0, **kw)
        semi = montecarlo.required_duration_semi_analytic(rng=np.random.default_rng(2),
                                                          trials=3000, max_duration_s=2.0, **kw)
        f, s = montecarlo.duration_statistics(full), montecarlo.duration_statistics(semi)
        assert f.acquired == 1.0 and s.acquired == 1.0
        # grid-wide Pfa: the approximation is exact to ≈ Pfa; per-cell Pfa: the independence of
        # successive noise maxima makes it ≈ 10 % optimistic (measured)
        assert s.mean_s == pytest.approx(f.mean_s, rel=0.05 if scope == "grid" else 0.15), scope
        grid_t = np.arange(0.01, 0.3, 0.01)
        cdf_gap = np.max(np.abs(montecarlo.empirical_cdf(full, grid_t)
                                - montecarlo.empirical_cdf(semi, grid_t)))
        assert cdf_gap < 0.1, scope
    # weaker signals need longer; longer Tp needs less signal at 20 dB-Hz
    d = {tp: montecarlo.duration_statistics(montecarlo.required_duration_semi_analytic(
        20.0, tp, 2046 * 41, np.random.default_rng(tp), trials=500)).mean_s for tp in (1, 10)}
    assert d[10] < d[1]
    assert montecarlo.overall_acquisition_time_s(1.0, 10, 0.002) == pytest.approx(1.2)
