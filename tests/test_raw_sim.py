"""Raw measurement simulator: the error budget adds up, the noise processes have the stated
statistics, and the truth Dopplers agree with the truth ranges."""

from pathlib import Path

import numpy as np
import pytest

from estimators.gnss import geodesy, orbit, raw_sim
from estimators.gnss.pvt import pseudorange_sigma_m
from estimators.gnss.time import C_MPS, F_L1_HZ, gps_to_utc_ns
from recorders.rinex import read_ephemeris_json

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "gps_ephemeris.json"
LAT, LON = np.radians(43.5647), np.radians(1.4805)


@pytest.fixture(scope="module")
def nav():
    return read_ephemeris_json(DATASET)


def _trajectory(n=300, speed_enu=(12.0, -5.0, 0.3)):
    start = geodesy.geodetic_to_ecef(LAT, LON, 150.0)
    v = geodesy.rot_ecef_to_enu(LAT, LON).T @ np.asarray(speed_enu)
    t0 = gps_to_utc_ns(2155, 3 * 86400 + 18 * 3600.0)
    utc = t0 + np.arange(n, dtype=np.int64) * 1_000_000_000
    return utc, start + np.arange(n)[:, None] * v, np.tile(v, (n, 1))


@pytest.fixture(scope="module")
def sim(nav):
    utc, pos, vel = _trajectory()
    eps = raw_sim.simulate_raw(nav.ephemerides, utc, pos, vel, np.random.default_rng(7),
                               iono_alpha=nav.iono_alpha, iono_beta=nav.iono_beta)
    return utc, pos, vel, eps


def test_pseudorange_budget_adds_up(sim):
    _, pos, _, eps = sim
    for k, e in enumerate(eps):
        assert len(e.prn) >= 6
        modelled = (C_MPS * e.rx_clock_bias_s - e.sat_clock_m + e.iono_m + e.tropo_m
                    + e.multipath_m + e.noise_m)
        np.testing.assert_allclose(e.pseudorange_m - e.range_true_m, modelled, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(e.sat_pos_ecef_m - pos[k], axis=1),
                                   e.range_true_m, atol=1e-6)
        dop = (e.doppler_sat_true_hz + e.doppler_user_true_hz + e.doppler_rx_clock_hz
               + e.doppler_noise_hz)
        np.testing.assert_allclose(e.doppler_hz, dop, atol=1e-9)
        assert np.all(e.iono_m > 0) and np.all(e.tropo_m > 2.0)
        assert np.all(np.degrees(e.el_rad) >= 5.0)


def test_truth_geometry_is_the_orbit_code(sim, nav):
    _, pos, _, eps = sim
    e = eps[10]
    true_tow = e.tow_s - e.rx_clock_bias_s
    for j, prn in enumerate(e.prn):
        eph = orbit.select_ephemeris(nav.ephemerides, int(prn), e.week, e.tow_s)
        tau = e.range_true_m[j] / C_MPS
        st = orbit.satellite_state(eph, e.week, true_tow - tau)
        np.testing.assert_allclose(orbit.sagnac_rotate(st.pos_ecef_m, tau), e.sat_pos_ecef_m[j],
                                   atol=1e-4)
        assert e.sat_clock_m[j] == pytest.approx(C_MPS * st.clock_bias_s, abs=1e-6)


def test_true_doppler_is_range_rate(sim):
    _, _, _, eps = sim
    for k in range(1, len(eps) - 1, 37):
        a, b, c = eps[k - 1], eps[k], eps[k + 1]
        common = np.intersect1d(np.intersect1d(a.prn, b.prn), c.prn)
        ia, ib, ic = (np.searchsorted(x.prn, common) for x in (a, b, c))
        rate = (c.range_true_m[ic] - a.range_true_m[ia]) / 2.0
        geometric = b.doppler_sat_true_hz[ib] + b.doppler_user_true_hz[ib]
        sat_clk = geometric + F_L1_HZ / C_MPS * rate  # what is left is the satellite clock term
        assert np.all(np.abs(sat_clk) < 0.1)
        np.testing.assert_allclose(b.doppler_rx_clock_hz, -F_L1_HZ * b.rx_clock_drift_sps)


def test_noise_scaled_with_cn0_and_multipath_is_gauss_markov(sim):
    _, _, _, eps = sim
    z = np.concatenate([e.noise_m / pseudorange_sigma_m(e.cn0_dbhz) for e in eps])
    assert np.std(z) == pytest.approx(1.0, abs=0.05) and abs(np.mean(z)) < 0.05
    zd = np.concatenate([e.doppler_noise_hz / pseudorange_sigma_m(e.cn0_dbhz, 0.1) for e in eps])
    assert np.std(zd) == pytest.approx(1.0, abs=0.05)
    cn0 = np.concatenate([e.cn0_dbhz for e in eps])
    assert 33.0 < cn0.min() and cn0.max() < 52.0
    rng = np.random.default_rng(0)
    t = np.arange(20000, dtype=np.int64) * 1_000_000_000
    gm = raw_sim.gauss_markov(t, 2.0, 20.0, rng.standard_normal((20000, 4)))
    assert np.std(gm) == pytest.approx(2.0, rel=0.1)
    lag = np.mean(gm[20:] * gm[:-20]) / np.mean(gm * gm)
    assert lag == pytest.approx(np.exp(-1.0), abs=0.08)


def test_clock_follows_allan_model():
    rng = np.random.default_rng(5)
    t = np.arange(20001, dtype=np.int64) * 1_000_000_000
    allan = raw_sim.ClockAllan()
    bias, drift = raw_sim.simulate_clock(t, rng, allan, 0.0, 0.0)
    q = raw_sim.clock_process_noise_s2(1.0, allan)
    d_drift = np.diff(drift)
    assert np.var(d_drift) == pytest.approx(q[1, 1], rel=0.05)
    w_bias = np.diff(bias) - drift[:-1]
    assert np.var(w_bias) == pytest.approx(q[0, 0], rel=0.05)
    assert np.mean(w_bias * d_drift) == pytest.approx(q[0, 1], rel=0.15)
    # continuous model (white + random-walk FM): two half steps equal one full step exactly,
    # so the clock is right at any propagation rate (flicker is folded in as an approximation)
    no_flicker = raw_sim.ClockAllan(allan.h0, 0.0, allan.h_m2)
    q_half = raw_sim.clock_process_noise_s2(0.5, no_flicker)
    phi = np.array([[1.0, 0.5], [0.0, 1.0]])
    np.testing.assert_allclose(phi @ q_half @ phi.T + q_half,
                               raw_sim.clock_process_noise_s2(1.0, no_flicker), rtol=1e-12)


def test_deterministic_and_masks(nav):
    utc, pos, vel = _trajectory(40)
    kw = dict(iono_alpha=nav.iono_alpha, iono_beta=nav.iono_beta)
    a = raw_sim.simulate_raw(nav.ephemerides, utc, pos, vel, np.random.default_rng(1), **kw)
    b = raw_sim.simulate_raw(nav.ephemerides, utc, pos, vel, np.random.default_rng(1), **kw)
    c = raw_sim.simulate_raw(nav.ephemerides, utc, pos, vel, np.random.default_rng(2), **kw)
    for x, y, z in zip(a, b, c, strict=True):
        np.testing.assert_array_equal(x.pseudorange_m, y.pseudorange_m)
        np.testing.assert_array_equal(x.doppler_hz, y.doppler_hz)
        assert not np.array_equal(x.pseudorange_m, z.pseudorange_m)
    mask = np.ones((40, 32), bool)
    mask[:, a[0].prn[0] - 1] = False
    mask[20:, :] = False
    m = raw_sim.simulate_raw(nav.ephemerides, utc, pos, vel, np.random.default_rng(1),
                             visibility_mask=mask, **kw)
    assert all(a[0].prn[0] not in e.prn for e in m[:20])
    assert all(len(e.prn) == 0 for e in m[20:])
    # the mask does not change the other satellites' draws (fixed draw order)
    j = np.searchsorted(a[3].prn, m[3].prn)
    np.testing.assert_array_equal(m[3].pseudorange_m, a[3].pseudorange_m[j])
    high = raw_sim.simulate_raw(nav.ephemerides, utc, pos, vel, np.random.default_rng(1),
                                raw_sim.RawSimConfig(elevation_mask_deg=30.0), **kw)
    assert all(np.all(np.degrees(e.el_rad) >= 30.0) for e in high)
    assert sum(len(e.prn) for e in high) < sum(len(e.prn) for e in a)
